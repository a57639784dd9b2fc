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


def test_gamma_outside_zero_one_is_refused():
    ep = _episode([1.0, 2.0], terminated=False)
    with pytest.raises(ValueError, match="gamma"):
        critic_vs_monte_carlo(ep, lambda td: td["q"], gamma=1.0)
    _, g, valid = critic_vs_monte_carlo(ep, lambda td: td["q"], gamma=0.0)
    assert valid.all() and torch.equal(g, torch.tensor([1.0, 2.0], dtype=torch.double))


@pytest.mark.parametrize("algorithm", ["td3", "ddpg"])
def test_critic_estimate_is_the_trained_first_critic(algorithm):
    from airl_torchrl.trainer import make_replay_buffer

    env = make_env("Pendulum-v1", seed=0)
    agent = make_agent(env, AgentConfig(algorithm=algorithm, hidden=(16, 16), tau=0.5))
    rb = make_replay_buffer(1000, 32)
    rb.extend(env.rollout(200, break_when_any_done=False))
    for _ in range(4):
        agent.update(rb.sample())
    td = env.rollout(5, agent.policy_eval)
    q = agent.critic_estimate(td)
    assert q.shape == (5, 1)
    loss = agent.loss
    if algorithm == "ddpg":
        net, online, target = loss.value_network, loss.value_network_params, loss.target_value_network_params
    else:
        net, online, target = (loss.qvalue_network, loss.qvalue_network_params[0],
                               loss.target_qvalue_network_params[0])
    with target.to_module(net):
        q_target = net(td.select(*net.in_keys).clone()).get(net.out_keys[0])
    assert not torch.allclose(q, q_target)  # the online critic, not its target
    if algorithm == "td3":  # and the first of the twins
        with loss.qvalue_network_params[1].to_module(net):
            q_twin = net(td.select(*net.in_keys).clone()).get(net.out_keys[0])
        assert not torch.allclose(q, q_twin)
    m = evaluate(env, agent.policy_eval, episodes=2, max_steps=20, critic=agent.critic_estimate,
                 gamma=0.5)  # horizon 7 < 20 steps: some G_t are trusted
    assert {"critic_bias", "critic_error_std", "critic_q0", "mc_return0"} <= set(m)
    assert math.isfinite(m["critic_bias"]) and math.isfinite(m["critic_q0"])


def test_eval_critic_is_refused_for_sac(tmp_path):
    from airl_torchrl.trainer import Trainer, TrainerConfig

    env = make_env("Pendulum-v1", seed=0)
    agent = make_agent(env, AgentConfig(hidden=(16, 16)))
    with pytest.raises(ValueError, match="TD3 or DDPG only"):
        Trainer(TrainerConfig(eval_critic=True), env, env, agent, tmp_path)
