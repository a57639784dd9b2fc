"""The agent's input normalisation (AgentConfig.obs_loc / obs_scale, obs_norm="expert"): every
network reads (s - loc) / scale, absorbing states pass unchanged, FastSACLoss and the AIRL
log pi agree with the TorchRL modules, artifacts keep it, and bad input is an error."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from airl_torchrl.configs import Demos
from airl_torchrl import make_env
from airl_torchrl.agents import AgentConfig, load_policy, make_agent, save_policy
from airl_torchrl.modules import ObsNorm, find_obs_norm
from airl_torchrl.transforms import AbsorbingState

LOC, SCALE = (0.5, -0.2, 1.0), (0.1, 2.0, 0.5)  # Pendulum-v1: (cos, sin, angular velocity)


def _pair(**cfg):
    """The same networks (same seed) with and without the normalisation."""
    env = make_env("Pendulum-v1", seed=0)
    torch.manual_seed(0)
    normed = make_agent(env, AgentConfig(hidden=(16, 16), obs_loc=LOC, obs_scale=SCALE, **cfg))
    torch.manual_seed(0)
    raw = make_agent(env, AgentConfig(hidden=(16, 16), **cfg))
    return env, normed, raw


def _critic_out(agent, obs, act):
    loss = agent.loss
    if hasattr(loss, "qvalue_network"):
        net, params, key = loss.qvalue_network, loss.qvalue_network_params[0], "state_action_value"
    else:
        net, params, key = loss.value_network, loss.value_network_params, "state_action_value"
    with params.to_module(net):
        return net(TensorDict({"observation": obs, "action": act}, [len(obs)]))[key]


@pytest.mark.parametrize("cfg", [dict(algorithm="sac"), dict(algorithm="sac", actor="mcp", mcp_primitives=2),
                                 dict(algorithm="td3"), dict(algorithm="ddpg")])
def test_normalised_networks_read_the_normalised_observation(cfg):
    env, normed, raw = _pair(**cfg)
    obs = env.rollout(20)["observation"]
    act = torch.rand(20, 1) * 4 - 2
    z = (obs - torch.tensor(LOC)) / torch.tensor(SCALE)
    assert not torch.allclose(z, obs)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        a_norm = normed.policy_eval(TensorDict({"observation": obs}, [20]))["action"]
        a_raw = raw.policy_eval(TensorDict({"observation": z}, [20]))["action"]
        a_raw_on_obs = raw.policy_eval(TensorDict({"observation": obs}, [20]))["action"]
        q_norm, q_raw = _critic_out(normed, obs, act), _critic_out(raw, z, act)
    torch.testing.assert_close(a_norm, a_raw)
    assert not torch.allclose(a_norm, a_raw_on_obs)  # the normalisation is not a no-op
    torch.testing.assert_close(q_norm, q_raw)


def test_absorbing_states_pass_the_normalisation_unchanged():
    norm = ObsNorm([1.0, 2.0, 0.0], [0.5, 4.0, 1.0], absorbing=True)
    obs = torch.tensor([[2.0, 6.0, 0.0], [0.0, 0.0, 1.0]])  # a real state, the absorbing state
    torch.testing.assert_close(norm(obs), torch.tensor([[2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))
    # the agent picks the flag from its env
    absorbing_env = make_env("PointMazeLeft-v0", transforms=[AbsorbingState()])
    cfg = AgentConfig(hidden=(8,), obs_loc=(0.3, 0.5, 0.0, 0.0), obs_scale=(0.1, 0.1, 1.0, 1.0))
    assert find_obs_norm(make_agent(absorbing_env, cfg).policy_eval).absorbing
    cfg = AgentConfig(hidden=(8,), obs_loc=(0.3, 0.5, 0.0), obs_scale=(0.1, 0.1, 1.0))
    assert not find_obs_norm(make_agent(make_env("PointMazeLeft-v0"), cfg).policy_eval).absorbing


def _batches(env, n=3):
    from airl_torchrl.trainer import make_replay_buffer

    torch.manual_seed(1)
    rb = make_replay_buffer(1000, 64)
    rb.extend(env.rollout(300, break_when_any_done=False))
    torch.manual_seed(2)
    out = []
    for i in range(n):
        b = rb.sample().clone()
        b["next", "terminated"][i::4] = True
        out.append(b)
    return out


def _losses_and_step(agent, batches):
    p0 = torch.cat([p.detach().reshape(-1) for p in agent.loss.parameters()])
    torch.manual_seed(3)
    losses = [agent.update(b.clone()) for b in batches]
    return losses, torch.cat([p.detach().reshape(-1) for p in agent.loss.parameters()]) - p0


@pytest.mark.parametrize("absorbing", [False, True])
def test_fast_sac_loss_with_normalised_inputs_gives_sacloss_losses_and_updates(absorbing):
    from airl_torchrl.objectives.sac_fast import FastSACLoss

    env = make_env("Pendulum-v1", seed=0, transforms=[AbsorbingState()] if absorbing else [])
    loc, scale = (*LOC, 0.0)[:4 if absorbing else 3], (*SCALE, 1.0)[:4 if absorbing else 3]
    agents = []
    for sac_loss in ("torchrl", "fast"):
        torch.manual_seed(0)
        agents.append(make_agent(env, AgentConfig(hidden=(16, 16), obs_loc=loc, obs_scale=scale,
                                                  sac_loss=sac_loss, fused_optimizer=False)))
    assert isinstance(agents[1].loss, FastSACLoss) and agents[1].loss._actor_norm is absorbing
    batches = _batches(env)
    if absorbing:  # some absorbing states (zeros, indicator 1), as a terminating env would give
        for b in batches:
            b["next", "observation"][::5] = torch.tensor([0.0, 0.0, 0.0, 1.0])
    (lp, dp), (lf, df) = (_losses_and_step(a, batches) for a in agents)
    for a, b in zip(lf, lp):
        for k in ("loss_actor", "loss_qvalue", "loss_alpha", "entropy"):
            torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-5)
    assert dp.norm() > 0 and (df - dp).norm() <= 1e-4 * dp.norm()
    # the buffers are not trained, and the optimizers hold only parameters
    for agent in agents:
        for norm in (find_obs_norm(agent.loss.actor_network),):
            assert norm is not None
        assert all(isinstance(p, torch.nn.Parameter) for g in agent.groups
                   for group in g.optimizer.param_groups for p in group["params"])
        for key, t in agent.loss.actor_network_params.items(True, True):
            if key[-1] in ("loc", "scale") and "norm" in key:
                torch.testing.assert_close(t, torch.tensor(loc if key[-1] == "loc" else scale))


def test_closed_form_log_pi_with_normalised_inputs_is_the_actors_density():
    from airl_torchrl.objectives import AIRLLoss

    env, normed, _ = _pair(sac_loss="fast")
    airl = AIRLLoss(torch.nn.Identity(), normed.policy_eval, action_low=-2.0, action_high=2.0)
    obs = env.rollout(9)["observation"]
    act = torch.linspace(-1.99, 1.99, 9).unsqueeze(-1)
    ref = airl.log_pi(obs, act)  # the TanhNormal path of the actor module
    mine = normed.loss.log_prob(obs, act).unsqueeze(-1)
    assert ref.std() > 0.1
    torch.testing.assert_close(mine, ref, atol=1e-4, rtol=1e-5)


def test_policy_artifact_keeps_the_normalisation(tmp_path):
    env, normed, _ = _pair()
    save_policy(tmp_path / "p.pt", normed, "Pendulum-v1", env)
    actor = load_policy(tmp_path / "p.pt", env)
    torch.testing.assert_close(find_obs_norm(actor).scale, torch.tensor(SCALE))
    obs = env.rollout(5)["observation"]
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        torch.testing.assert_close(actor(TensorDict({"observation": obs}, [5]))["action"],
                                   normed.policy_eval(TensorDict({"observation": obs}, [5]))["action"])


@pytest.mark.parametrize("bad, match", [
    (dict(obs_loc=(0.0, 0.0, 0.0)), "go together"),
    (dict(obs_scale=(1.0, 1.0, 1.0)), "go together"),
    (dict(obs_loc=(0.0, 0.0), obs_scale=(1.0, 1.0, 1.0)), "entries"),
    (dict(obs_loc=(0.0, 0.0, 0.0), obs_scale=(1.0, 0.0, 1.0)), "positive"),
    (dict(obs_norm="running"), "obs_norm"),
])
def test_bad_normalisation_config_is_rejected(bad, match):
    with pytest.raises(ValueError, match=match):
        AgentConfig(**bad)


def test_normalisation_that_does_not_fit_the_env_is_named():
    env = make_env("Pendulum-v1")
    with pytest.raises(ValueError, match="has 3"):
        make_agent(env, AgentConfig(hidden=(8,), obs_loc=(0.0, 0.0), obs_scale=(1.0, 1.0)))
    with pytest.raises(ValueError, match="imitation recipes"):
        make_agent(env, AgentConfig(hidden=(8,), obs_norm="expert"))


def test_imitation_and_transfer_normalise_by_the_expert_states(tmp_path):
    from test_imitation import tiny_cfg
    from test_transfer import transfer_cfg

    from airl_torchrl.imitation import build_imitation_run, expert_state_stats, load_expert_data
    from airl_torchrl.imitation import save_reward_artifact
    from airl_torchrl.transfer import build_transfer_run

    trainer = build_imitation_run(tiny_cfg(tmp_path, agent__obs_norm="expert"), 0, tmp_path / "s0")
    expert = load_expert_data(Demos(n_trajectories=3), "PointMazeLeft-v0", absorbing=True)
    loc, scale = expert_state_stats(expert, True)
    norm = find_obs_norm(trainer.agent.policy_eval)
    torch.testing.assert_close(norm.loc, loc)
    torch.testing.assert_close(norm.scale, scale)
    assert norm.absorbing and scale[0] < 0.1  # the maze's x: magnified more than 10 times
    trainer.train()  # the AIRL update runs with it (FastSACLoss' closed-form log pi included)
    save_reward_artifact(tmp_path / "reward.pt", trainer)
    # the transfer stage takes the normalisation of the demonstrations r_psi was learned from
    cfg = transfer_cfg(tmp_path, "agent.obs_norm=expert", "demos.n_trajectories=3")
    t = build_transfer_run(cfg, 0, tmp_path / "t", tmp_path / "reward.pt")
    torch.testing.assert_close(find_obs_norm(t.agent.policy_eval).scale, scale)
