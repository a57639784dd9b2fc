"""The critic-vs-Monte-Carlo evaluation (chapter 4's variance question) on hand-made episodes."""
import math

import pytest
import torch
from tensordict import TensorDict

from airl_torchrl import make_env
from airl_torchrl.agents import AgentConfig, make_agent
from airl_torchrl.evaluation import critic_vs_monte_carlo, evaluate


def _episode(rewards, terminated):
    n = len(rewards)
    term = torch.zeros(n, 1, dtype=torch.bool)
    term[-1] = terminated
    return TensorDict({"q": torch.arange(n, dtype=torch.float32).unsqueeze(-1),
                       "next": {"reward": torch.tensor(rewards).unsqueeze(-1),
                                "terminated": term}}, [n])


def test_monte_carlo_returns_and_valid_steps_by_hand():
    ep = _episode([1.0, 2.0, 3.0], terminated=True)
    q, g, valid = critic_vs_monte_carlo(ep, lambda td: td["q"], gamma=0.5)
    assert torch.allclose(g, torch.tensor([1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3, 3.0], dtype=torch.double))
    assert torch.equal(q, torch.tensor([0.0, 1.0, 2.0], dtype=torch.double))
    assert valid.all()  # a terminated episode has its exact return everywhere
    # truncated: the last ceil(log 0.01 / log gamma) steps lack their tail
    ep = _episode([1.0] * 10, terminated=False)
    _, _, valid = critic_vs_monte_carlo(ep, lambda td: td["q"], gamma=0.5)
    horizon = math.ceil(math.log(0.01) / math.log(0.5))  # 7
    assert valid.tolist() == [True] * (10 - horizon) + [False] * horizon


@pytest.mark.parametrize("algorithm", ["sac", "td3", "ddpg"])
def test_critic_estimate_is_the_first_critic(algorithm):
    env = make_env("Pendulum-v1", seed=0)
    agent = make_agent(env, AgentConfig(algorithm=algorithm, hidden=(16, 16)))
    td = env.rollout(5, agent.policy_eval)
    q = agent.critic_estimate(td)
    assert q.shape == (5, 1)
    loss = agent.loss
    net = loss.value_network if algorithm == "ddpg" else loss.qvalue_network
    params = loss.value_network_params if algorithm == "ddpg" else loss.qvalue_network_params[0]
    with params.to_module(net):
        expected = net(td.select(*net.in_keys).clone()).get(net.out_keys[0])
    assert torch.equal(q, expected)
    m = evaluate(env, agent.policy_eval, episodes=2, max_steps=20, critic=agent.critic_estimate,
                 gamma=0.5)  # horizon 7 < 20 steps: some G_t are trusted
    assert {"critic_bias", "critic_error_std", "critic_q0", "mc_return0"} <= set(m)
    assert math.isfinite(m["critic_bias"]) and m["critic_error_std"] >= 0
