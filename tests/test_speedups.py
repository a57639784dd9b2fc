"""Every speed-up of docs/performance.md gives the plain path's numbers on a fixed batch
(within bf16's tolerance where bf16 is used). No timing here: timing is the benchmark's job."""
import copy
import warnings

import pytest
import torch

from airl_torchrl import make_env
from airl_torchrl.agents import AgentConfig, make_agent
from airl_torchrl.trainer import DirectStepper, make_replay_buffer
from torchrl.collectors import Collector


def _agent_and_batch(seed=0, **overrides):
    torch.manual_seed(seed)
    env = make_env("Pendulum-v1", seed=seed)
    agent = make_agent(env, AgentConfig(hidden=(32, 32), **overrides))
    torch.manual_seed(1)
    data = env.rollout(300, break_when_any_done=False)
    rb = make_replay_buffer(1000, 64)
    rb.extend(data)
    torch.manual_seed(2)
    return agent, [rb.sample().clone() for _ in range(3)]


def _run(agent, batches, seed=3):
    """Losses of each update and the parameter change of all updates together."""
    p0 = torch.cat([p.detach().reshape(-1) for p in agent.loss.parameters()])
    torch.manual_seed(seed)  # SAC's actions are sampled: the same noise on both paths
    losses = [agent.update(b.clone()) for b in batches]
    params = torch.cat([p.detach().reshape(-1) for p in agent.loss.parameters()])
    return losses, params - p0


def _compare(fast, plain, atol, keys=("loss_actor", "loss_qvalue"), step_rtol=None):
    """Same losses within ``atol``; the same parameter *change* within ``step_rtol`` of its norm
    (the change is ~1e-3 per entry: comparing parameters themselves could not fail)."""
    (lf, df), (lp, dp) = fast, plain
    for a, b in zip(lf, lp):
        for k in keys:
            assert torch.allclose(a[k], b[k], rtol=atol, atol=atol), (k, a[k], b[k])
    assert dp.norm() > 0
    assert (df - dp).norm() <= (step_rtol or atol) * dp.norm(), float((df - dp).norm() / dp.norm())


@pytest.mark.parametrize("algorithm", ["sac", "td3"])
def test_fused_adam_gives_the_plain_updates(algorithm):
    plain = _run(*_agent_and_batch(algorithm=algorithm, fused_optimizer=False))
    fused = _run(*_agent_and_batch(algorithm=algorithm, fused_optimizer=True))
    _compare(fused, plain, 1e-5, step_rtol=1e-4)  # equal up to float rounding, not bitwise


@pytest.fixture
def eager_rng():
    """Compiled code draws SAC's action noise from its own RNG unless told to use eager's
    (inductor's own config patcher: a monkeypatched attribute does not survive its undo)."""
    import torch._inductor.config as inductor_config

    with inductor_config.patch(fallback_random=True):
        yield


def test_compiled_update_gives_the_eager_losses_and_parameters(eager_rng):
    from torch._dynamo.utils import counters

    counters.clear()
    plain = _run(*_agent_and_batch(fused_optimizer=False))
    assert not counters["stats"]["unique_graphs"]
    compiled = _run(*_agent_and_batch(fused_optimizer=False, compile=True))
    assert counters["stats"]["unique_graphs"] >= 1  # the update did run through dynamo
    _compare(compiled, plain, 1e-4, step_rtol=1e-3)


def test_bf16_autocast_stays_within_bf16_tolerance():
    agent, batches = _agent_and_batch()
    plain = _run(agent, batches)
    agent16, batches16 = _agent_and_batch(bf16=True)
    fast = _run(agent16, batches16)
    # autocast engaged: bf16 rounding shows in every loss, within bf16's ~3 significant digits
    assert all(not torch.equal(f[k], p[k]) for f, p in zip(fast[0], plain[0])
               for k in ("loss_actor", "loss_qvalue"))
    _compare(fast, plain, 5e-2, step_rtol=0.25)
    # the master weights stay fp32
    assert all(p.dtype == torch.float32 for p in agent16.loss.parameters())


@pytest.mark.parametrize("algorithm", ["td3", "sac"])
def test_direct_stepping_yields_the_collectors_transitions(algorithm):
    def transitions(direct):
        torch.manual_seed(0)
        env = make_env("Pendulum-v1", seed=0)
        agent = make_agent(env, AgentConfig(algorithm=algorithm, hidden=(16, 16)))
        frames = (DirectStepper(env, agent.policy_explore, 250, 10) if direct else  # past a reset (200)
                  Collector(env, agent.policy_explore, frames_per_batch=1, total_frames=250,
                            init_random_frames=10))
        torch.manual_seed(1)  # after building: the Collector draws from the RNG when it is built
        keys = list(env.fake_tensordict().keys(True, True))
        out = torch.cat([d.reshape(-1).select(*keys) for d in frames])
        frames.shutdown()
        with torch.no_grad():
            greedy = agent.policy_eval(out.select("observation").clone())["action"]
        return out, greedy

    (a, greedy), (b, _) = transitions(True), transitions(False)
    for key in a.keys(True, True):  # every env key: observations, rewards, done flags, counters
        assert torch.equal(a[key], b[key]), key
    assert not torch.allclose(a["action"][10:], greedy[10:])  # exploration (RANDOM mode) is on


def test_fast_exploration_policy_gives_the_actor_modules_transitions():
    """FastSACExploration (the trainer's direct stepping with FastSACLoss) draws what the
    actor module draws: the module's transitions through the Collector, bit for bit."""
    def transitions(fast):
        torch.manual_seed(0)
        env = make_env("Pendulum-v1", seed=0)
        agent = make_agent(env, AgentConfig(hidden=(16, 16), sac_loss="fast"))
        assert agent.fast_policy_explore is not None
        frames = (DirectStepper(env, agent.fast_policy_explore, 250, 10) if fast else
                  Collector(env, agent.policy_explore, frames_per_batch=1, total_frames=250,
                            init_random_frames=10))
        torch.manual_seed(1)
        keys = list(env.fake_tensordict().keys(True, True))
        out = torch.cat([d.reshape(-1).select(*keys) for d in frames])
        frames.shutdown()
        return out

    a, b = transitions(True), transitions(False)
    for key in a.keys(True, True):
        assert torch.equal(a[key], b[key]), key
    assert a["action"][10:].std() > 0.1  # sampled, past the random warm-up
    assert make_agent(make_env("Pendulum-v1"), AgentConfig(hidden=(8, 8))).fast_policy_explore is None


class _ToyFloat64Env:
    """A gymnasium env with float64 observations and actions and a reward on the action
    (DoubleToFloat's inverse hands it float64 actions); random-walk terminations."""

    @staticmethod
    def make():
        import gymnasium as gym
        import numpy as np

        class Toy(gym.Env):
            observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float64)
            action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float64)

            def reset(self, seed=None, options=None):
                super().reset(seed=seed)
                self.x = self.np_random.normal(size=2)
                return self.x.copy(), {}

            def step(self, a):
                self.x = self.x + 0.3 * self.np_random.normal(size=2) + 0.1 * a[0]
                return self.x.copy(), float(-np.square(a).sum() / 3.0), bool(abs(self.x[0]) > 2), False, {}

        if "AirlTorchrlToyF64-v0" not in gym.registry:
            gym.register("AirlTorchrlToyF64-v0", entry_point=lambda: Toy(), max_episode_steps=25)
        return "AirlTorchrlToyF64-v0"


NO_ABSORBING = "none"


@pytest.mark.parametrize("env_id,absorbing,max_steps,algorithm,demo_starts", [
    ("Hopper-v5", NO_ABSORBING, None, "sac", False), ("Hopper-v5", 1, None, "sac", False),
    ("Hopper-v5", 3, None, "sac", False), ("Pendulum-v1", NO_ABSORBING, None, "sac", False),
    ("Hopper-v5", 1, None, "td3", False),
    # the time limit inside the absorbing phase: s_a until truncation, or 2 steps of it
    ("Hopper-v5", None, 40, "sac", False), ("Hopper-v5", 2, 40, "sac", False),
    ("toy_float64", NO_ABSORBING, None, "sac", False), ("toy_float64", 1, None, "sac", False),
    # half the episodes from demonstration states (the imitation recipes' demos.start_prob)
    ("Hopper-v5", 1, None, "sac", True)])
def test_lean_stepping_yields_the_direct_steppers_transitions(env_id, absorbing, max_steps,
                                                              algorithm, demo_starts):
    """LeanStepper (make_env's transforms written out over the gymnasium env) against
    DirectStepper (TorchRL's env step), bit for bit: Hopper's random actions end episodes by
    termination every ~20 steps (with absorbing states: s_a, then s_a -> s_a until truncation),
    Pendulum's by truncation at 200, a toy env's float64 actions enter its reward; random
    warm-up, then FastSAC's sampled policy or TD3's exploration module (a TorchRL module that
    writes more than the action)."""
    from airl_torchrl.envs.lean import LeanStepper
    from airl_torchrl.transforms import AbsorbingState, DemoStartStates

    env_id = _ToyFloat64Env.make() if env_id == "toy_float64" else env_id
    kwargs = {} if max_steps is None else {"max_episode_steps": max_steps}
    states = make_env(env_id, seed=2).rollout(40)["observation"] if demo_starts else None

    def transitions(stepper):
        torch.manual_seed(0)
        transforms = [] if absorbing == NO_ABSORBING else [AbsorbingState(absorbing_steps=absorbing)]
        if demo_starts:
            transforms.insert(0, DemoStartStates(states, 0.5, generator=torch.Generator().manual_seed(5)))
        env = make_env(env_id, seed=0, transforms=transforms, **kwargs)
        agent = make_agent(env, AgentConfig(algorithm=algorithm, hidden=(16, 16), sac_loss="fast"))
        torch.manual_seed(1)
        out = torch.stack(list(stepper(env, agent.fast_policy_explore or agent.policy_explore,
                                       260, 30)))
        return out, env

    (a, env), (b, _) = transitions(LeanStepper), transitions(DirectStepper)
    assert set(a.keys(True, True)) == set(env.fake_tensordict().keys(True, True))
    for key in b.keys(True, True):  # every env key: observations, rewards, flags, counters
        assert a[key].dtype == b[key].dtype and torch.equal(a[key], b[key]), key
    assert a["next", "done"].sum() >= (1 if env_id == "Pendulum-v1" else 3)  # past resets
    if absorbing not in (NO_ABSORBING, None):  # the absorbing path did run: s_a -> s_a
        assert (a["next", "absorbing_count"] == absorbing).sum() >= 2
    if max_steps is not None:  # some episodes ended by the time limit inside s_a
        assert (a["next", "truncated"] & (a["absorbing_count"] > 0)).any()
        assert (a["next", "absorbing_count"] > 2).any() == (absorbing is None)
    if demo_starts:  # some episodes did start from a demonstration state
        starts = a["observation"][a["is_init"].squeeze(-1), :-1]
        assert (starts[:, None] == states[None]).all(-1).any(-1).sum() >= 2
    assert a["action"][30:].std() > 0.1  # the policy's actions past the warm-up


def test_lean_stepping_hands_a_stateful_policy_what_step_mdp_does():
    """What a policy wrote at the previous step (its action, its own memory) is in its next
    input, across resets too, as TorchRL's step_mdp keeps it."""
    from airl_torchrl.envs.lean import LeanStepper

    def run(stepper):
        env = make_env("Hopper-v5", seed=0)
        seen = []

        def policy(td):
            memory = td.get("memory", None)
            seen.append((-1 if memory is None else int(memory), "action" in td.keys()))
            td.set("memory", torch.zeros((), dtype=torch.int64) if memory is None else memory + 1)
            return td.set("action", env.action_spec.rand())
        torch.manual_seed(0)
        out = torch.stack(list(stepper(env, policy, 120, 5)))
        return out, seen

    (a, seen_a), (b, seen_b) = run(LeanStepper), run(DirectStepper)
    assert seen_a == seen_b and seen_a[0] == (-1, True) and seen_a[-1] == (113, True)
    assert b["next", "done"].sum() >= 2  # the memory carried across resets
    for key in b.keys(True, True):
        assert torch.equal(a[key], b[key]), key


def test_lean_stepping_refuses_other_envs_and_the_trainer_falls_back(tmp_path):
    from torchrl.envs import (Compose, DoubleToFloat, GymEnv, InitTracker, RewardScaling,
                              RewardSum, StepCounter, TransformedEnv)

    from airl_torchrl.envs.lean import LeanStepper, LeanUnsupported
    from airl_torchrl.trainer import Trainer, TrainerConfig

    with pytest.raises(LeanUnsupported, match="not a TransformedEnv over a GymEnv"):
        LeanStepper(GymEnv("Pendulum-v1"), lambda td: td, 10)
    for base, counter, match in ((GymEnv("Pendulum-v1", frame_skip=2), StepCounter(), "frame skip"),
                                 (GymEnv("Pendulum-v1"), StepCounter(max_steps=50), "step limit")):
        odd = TransformedEnv(base, Compose(DoubleToFloat(), counter, RewardSum(), InitTracker()))
        with pytest.raises(LeanUnsupported, match=match):
            LeanStepper(odd, lambda td: td, 10)
    env = make_env("Pendulum-v1", seed=0)
    env.append_transform(RewardScaling(100.0, 1.0))  # Pendulum's own rewards are <= 0
    with pytest.raises(LeanUnsupported, match="RewardScaling"):
        LeanStepper(env, lambda td: td, 10)
    agent = make_agent(env, AgentConfig(hidden=(16, 16)))
    cfg = TrainerConfig(total_steps=60, warmup_steps=50, batch_size=16, eval_every=60,
                        eval_episodes=1, progress=False, collector="lean", save_buffer=False)
    trainer = Trainer(cfg, env, make_env("Pendulum-v1", seed=1), agent, tmp_path)
    with pytest.warns(UserWarning, match="stepped as with collector='direct'"):
        trainer.train()
    assert len(trainer.replay_buffer) == 60 and agent.num_updates == 11
    # the shifted rewards came through TorchRL's step: the fallback stepped the env as given
    assert trainer.replay_buffer[:]["next", "reward"].min() > 80
    # a make_env env: the lean stepper, silently
    env = make_env("Pendulum-v1", seed=0)
    trainer = Trainer(cfg, env, make_env("Pendulum-v1", seed=1),
                      make_agent(env, AgentConfig(hidden=(16, 16))), tmp_path / "lean")
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        assert isinstance(trainer._stepper(trainer.agent.policy_explore, 1, 0), LeanStepper)
        trainer.train()
    assert len(trainer.replay_buffer) == 60


def test_direct_stepping_refuses_a_batched_env():
    from torchrl.envs import SerialEnv

    env = SerialEnv(2, lambda: make_env("Pendulum-v1"))
    with pytest.raises(ValueError, match="unbatched"):
        DirectStepper(env, lambda td: td, 10)


def test_trainer_with_direct_stepping_trains_and_counts_episodes(tmp_path):
    from airl_torchrl.trainer import Trainer, TrainerConfig

    env, eval_env = make_env("Pendulum-v1", seed=0), make_env("Pendulum-v1", seed=1)
    agent = make_agent(env, AgentConfig(hidden=(16, 16)))
    cfg = TrainerConfig(total_steps=450, warmup_steps=100, batch_size=32, eval_every=450,
                        eval_episodes=1, progress=False, collector="direct", save_buffer=False)
    trainer = Trainer(cfg, env, eval_env, agent, tmp_path)
    trainer.train()
    assert len(trainer.replay_buffer) == 450 and trainer.episodes == 2  # Pendulum: 200 steps
    assert agent.num_updates == 351  # one per step from env step 100 on
    with pytest.raises(ValueError, match="collector must be one of"):
        TrainerConfig(collector="fast")


def test_resuming_keeps_the_configured_fused_setting():
    saved, _ = _agent_and_batch(fused_optimizer=False)
    state = saved.state_dict_full()
    agent, _ = _agent_and_batch(fused_optimizer=True)
    agent.load_state_dict_full(state)
    assert all(group["fused"] for g in agent.groups for group in g.optimizer.param_groups)


def _with_terminal_steps(batches):
    """Pendulum never terminates: mark some transitions terminal so y's (1 - d) is exercised."""
    out = []
    for i, b in enumerate(batches):
        b = b.clone()
        b["next", "terminated"][i::4] = True
        out.append(b)
    return out


@pytest.mark.parametrize("learn_alpha", [True, False])
def test_fast_sac_loss_gives_sacloss_losses_and_updates(learn_alpha):
    from airl_torchrl.objectives.sac_fast import FastSACLoss

    agent, batches = _agent_and_batch(learn_alpha=learn_alpha, fused_optimizer=False)
    fast_agent, _ = _agent_and_batch(learn_alpha=learn_alpha, fused_optimizer=False,
                                     sac_loss="fast")
    assert isinstance(fast_agent.loss, FastSACLoss) and not isinstance(agent.loss, FastSACLoss)
    batches = _with_terminal_steps(batches)
    assert any(b["next", "terminated"].any() for b in batches)
    # Pendulum's bounds are [-2, 2]: the affine part of the squashing is exercised too
    plain, fast = _run(agent, batches), _run(fast_agent, batches)
    keys = ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")
    _compare(fast, plain, 1e-5, keys=keys, step_rtol=1e-4)


def test_fast_sac_loss_target_by_hand():
    """y = r + gamma (1 - d) min_i[Q'_i(s', a') - alpha log pi(a'|s')] with a hand-drawn a'."""
    agent, batches = _agent_and_batch(sac_loss="fast")
    loss, b = agent.loss, _with_terminal_steps(batches)[0]
    torch.manual_seed(5)
    eps_next = torch.randn(b.shape[0], 1)
    torch.manual_seed(5)
    out = loss(b.clone())
    with torch.no_grad():
        a_next, lp_next = loss.policy(b["next", "observation"], eps_next)
        q_next = loss.q_values(b["next", "observation"], a_next, loss.target_qvalue_network_params)
        alpha = loss.log_alpha.exp()
        y = (b["next", "reward"].squeeze(-1) + 0.99 * (~b["next", "terminated"].squeeze(-1)).float()
             * (q_next - alpha * lp_next).min(0)[0])
        q = loss.q_values(b["observation"], b["action"], loss.qvalue_network_params)
    assert torch.allclose(out["loss_qvalue"], (q - y).pow(2).sum(0).mean(), atol=1e-5)


def test_fast_and_torchrl_sac_checkpoints_are_interchangeable():
    agent, _ = _agent_and_batch()
    fast, _ = _agent_and_batch(seed=7, sac_loss="fast")
    fast.load_state_dict_full(agent.state_dict_full())
    for (k, a), b in zip(agent.loss.state_dict().items(), fast.loss.state_dict().values()):
        assert torch.equal(a, b), k


def test_fast_sac_loss_refuses_networks_it_cannot_read():
    from airl_torchrl.modules.networks import make_qvalue, make_tanh_gaussian_actor
    from airl_torchrl.objectives.sac_fast import FastSACLoss

    env = make_env("Pendulum-v1")
    obs, act = env.observation_spec["observation"], env.action_spec_unbatched
    actor = make_tanh_gaussian_actor(obs, act, hidden=(8,), activation="tanh")
    qvalue = make_qvalue(obs, act, hidden=(8,), activation="tanh")
    loss = FastSACLoss(actor, qvalue, activation="tanh", action_spec=act)  # matches: accepted
    from torchrl.objectives import ValueEstimators

    with pytest.raises(ValueError, match="TD\\(0\\) target only"):
        loss.make_value_estimator(ValueEstimators.TDLambda)
    with pytest.raises(ValueError, match="differs from the TorchRL module"):
        FastSACLoss(actor, qvalue, activation="relu", action_spec=act)


def test_fast_sac_loss_reads_batches_as_sacloss_does():
    """FastSACLoss as a drop-in for SACLoss: a collector's [2, 8] batch gives the flat batch's
    losses (forward and forward_backward), obs_key is the actor's own, a missing entry is
    named, and an MCP actor is refused in one line."""
    from tensordict import TensorDict

    from airl_torchrl.modules import make_mcp_actor
    from airl_torchrl.modules.networks import make_qvalue, make_tanh_gaussian_actor
    from airl_torchrl.objectives.sac_fast import FastSACLoss

    agent, batches = _agent_and_batch(sac_loss="fast")
    loss, flat = agent.loss, _with_terminal_steps(batches)[0]
    keys = ("loss_actor", "loss_qvalue", "loss_alpha", "entropy")

    def losses(call, batch):
        torch.manual_seed(5)
        out = call(batch.clone())
        return torch.stack([out[k] for k in keys])

    for call in (loss, loss.forward_backward):
        torch.testing.assert_close(losses(call, flat.reshape(2, -1)), losses(call, flat))
    one = losses(loss, flat[0])  # one unbatched transition is a batch of one
    torch.testing.assert_close(one, losses(loss, flat[:1]))
    missing = flat.clone()
    del missing["next", "terminated"]
    with pytest.raises(KeyError, match="next/terminated"):
        loss(missing)
    env = make_env("Pendulum-v1")
    obs, act = env.observation_spec["observation"], env.action_spec_unbatched
    q = make_qvalue(obs, act, hidden=(8,), obs_key="obs")
    assert FastSACLoss(make_tanh_gaussian_actor(obs, act, hidden=(8,), obs_key="obs"), q,
                       action_spec=act).obs_key == "obs"
    mcp = make_mcp_actor(obs, act, num_primitives=2, trunk=(8,), gating=(8,))
    with pytest.raises(ValueError, match="needs the MLP actor"):
        FastSACLoss(mcp, make_qvalue(obs, act, hidden=(8,)), action_spec=act)


def test_mcp_actor_keeps_torchrl_sacloss():
    from torchrl.objectives import SACLoss

    from airl_torchrl.objectives.sac_fast import FastSACLoss

    env = make_env("Pendulum-v1")
    agent = make_agent(env, AgentConfig(hidden=(16, 16), actor="mcp", mcp_primitives=2,
                                        sac_loss="fast"))
    assert isinstance(agent.loss, SACLoss) and not isinstance(agent.loss, FastSACLoss)
    with pytest.raises(ValueError, match="sac_loss"):
        AgentConfig(sac_loss="quick")


def test_fast_sac_loss_compiles_and_gives_the_eager_numbers(eager_rng):
    from torch._dynamo.utils import counters

    counters.clear()
    eager = _run(*_agent_and_batch(fused_optimizer=False, sac_loss="fast"))
    compiled = _run(*_agent_and_batch(fused_optimizer=False, sac_loss="fast", compile=True))
    assert counters["stats"]["unique_graphs"] >= 1
    _compare(compiled, eager, 1e-4, step_rtol=1e-3)


def test_fast_sac_loss_keeps_output_layers_fp32_under_bf16():
    """bf16 hidden layers, fp32 heads: the losses stay far closer to fp32 than SACLoss under
    the same autocast (where the Q-values themselves come out of a bf16 matmul)."""
    def losses(**kw):
        agent, batches = _agent_and_batch(**kw)
        out = []
        for i, b in enumerate(batches):
            b = b.clone()
            b["next", "reward"] = b["next", "reward"] + 50.0  # Q ~ 50, not ~ 0
            torch.manual_seed(i)
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=kw.get("bf16", False)):
                o = agent.loss(b)
            out.append(torch.stack([o["loss_qvalue"], o["loss_actor"]]))
        return torch.stack(out)

    ref = losses(sac_loss="fast")
    err = {name: ((losses(sac_loss=name, bf16=True) - ref).abs() / ref.abs()).max()
           for name in ("torchrl", "fast")}
    assert 0 < err["fast"] < err["torchrl"] / 10, err  # autocast engaged, 10x more precise


def test_fast_sac_loss_leaves_the_rng_stream_alone():
    """A run with either SAC loss draws the same exploration noise for the same seed."""
    draws = []
    for sac_loss in ("torchrl", "fast"):
        torch.manual_seed(0)
        make_agent(make_env("Pendulum-v1"), AgentConfig(hidden=(16, 16), sac_loss=sac_loss))
        draws.append(torch.rand(3))
    assert torch.equal(*draws)


def test_fast_log_prob_is_the_actors_tanh_normal_density():
    """FastSACLoss.log_prob (closed form, for AIRL's log pi) equals the TorchRL actor's
    TanhNormal.log_prob on actions spread over Pendulum's [-2, 2], near the bounds included,
    also after an update (the loss' actor parameters are the module's)."""
    from airl_torchrl.objectives import AIRLLoss

    agent, batches = _agent_and_batch(sac_loss="fast")
    airl = AIRLLoss(torch.nn.Identity(), agent.policy_eval, action_low=-2.0, action_high=2.0)
    obs = batches[0]["observation"][:9]
    act = torch.tensor([-2.0, -1.9999, -1.5, -0.3, 0.0, 0.7, 1.2, 1.9999, 2.0]).unsqueeze(-1)
    for _ in range(2):
        ref = airl.log_pi(obs, act)  # the TanhNormal path (no policy_log_prob)
        clamped = act.clamp(airl.action_min, airl.action_max)
        mine = agent.loss.log_prob(obs, clamped).unsqueeze(-1)
        assert torch.isfinite(ref).all() and ref.std() > 0.5  # the bounds matter
        assert torch.allclose(mine, ref, atol=1e-4, rtol=1e-5), (mine - ref).abs().max()
        agent.update(batches[1].clone())
    with pytest.raises(RuntimeError):  # wrong observation width: no silent broadcasting
        agent.loss.log_prob(torch.zeros(2, 5), torch.zeros(2, 1))
    # any batch shape, as TanhNormal takes
    lp = agent.loss.log_prob(obs[:8].reshape(2, 4, 3), clamped[:8].reshape(2, 4, 1))
    assert lp.shape == (2, 4) and torch.allclose(lp.flatten(), agent.loss.log_prob(obs[:8], clamped[:8]))


def test_airl_loss_with_the_closed_form_log_pi_gives_the_same_losses():
    from tensordict import TensorDict

    from airl_torchrl.modules import AIRLDiscriminator
    from airl_torchrl.objectives import AIRLLoss

    agent, batches = _agent_and_batch(sac_loss="fast")
    torch.manual_seed(0)
    disc = AIRLDiscriminator(3, 1, gamma=0.99)
    plain = AIRLLoss(disc, agent.policy_eval, action_low=-2.0, action_high=2.0)
    fast = AIRLLoss(disc, agent.policy_eval, action_low=-2.0, action_high=2.0,
                    policy_log_prob=agent.loss.log_prob)
    batch = TensorDict({"expert": batches[0][:32], "policy": batches[1][:32]}, [])
    outs = []
    for loss in (plain, fast):
        torch.manual_seed(4)  # the gradient penalty's interpolation
        outs.append(loss(batch.clone()))
    for k in ("loss_discriminator", "loss_gradient_penalty", "d_expert", "d_policy"):
        assert torch.allclose(outs[0][k], outs[1][k], atol=1e-4, rtol=1e-4), k


def _disc_batch(obs_dim=3, act_dim=2, n=16, absorbing=False, seed=0):
    from tensordict import TensorDict

    torch.manual_seed(seed)
    def half():
        obs = torch.randn(n, obs_dim)
        if absorbing:  # a few absorbing states (zeros, indicator 1) on both sides
            obs[:3] = 0.0
            obs[:3, -1] = 1.0
        return TensorDict({"observation": obs, "action": torch.rand(n, act_dim) * 2 - 1,
                           ("next", "observation"): torch.randn(n, obs_dim),
                           ("next", "terminated"): torch.rand(n, 1) < 0.3}, [n])
    return TensorDict({"expert": half(), "policy": half()}, [])


def _discriminator_loss(kind, fast_actor, gp_weight=10.0, closed_form_gp=True):
    """(loss, absorbing) of a small AIRL ("airl_state", "airl_state_action",
    "airl_normalised_absorbing", "airl_relu") or DAC ("dac") discriminator, seeded weights."""
    from airl_torchrl.modules import AIRLDiscriminator, DACDiscriminator
    from airl_torchrl.objectives import AIRLLoss, DACLoss

    torch.manual_seed(0)
    absorbing = kind == "airl_normalised_absorbing"
    if kind == "dac":
        return DACLoss(DACDiscriminator(3, 1, hidden=(8, 8)), gp_weight=gp_weight,
                       closed_form_gp=closed_form_gp), absorbing
    disc = AIRLDiscriminator(3, 1, 0.9, hidden=(8, 8), absorbing=absorbing,
                             reward_input="state_action" if kind == "airl_state_action" else "state",
                             activation="relu" if kind == "airl_relu" else "tanh",
                             normalize_obs=absorbing)
    if absorbing:
        disc.set_obs_normalization(torch.tensor([0.1, -0.2, 0.0]), torch.tensor([0.5, 2.0, 1.0]))
    return AIRLLoss(disc, fast_actor.policy_eval, gp_weight=gp_weight, action_low=-2.0,
                    action_high=2.0, policy_log_prob=fast_actor.loss.log_prob,
                    closed_form_gp=closed_form_gp), absorbing


def _penalty_and_grads(loss, batch, seed=4):
    torch.manual_seed(seed)  # the penalty's interpolation weights
    gp = loss(batch.clone())["loss_gradient_penalty"]
    params = list(loss.discriminator.parameters())
    grads = torch.autograd.grad(gp, params, allow_unused=True)  # output biases do not enter it
    return gp, [torch.zeros_like(p) if g is None else g for p, g in zip(params, grads)]


@pytest.mark.parametrize("kind", ["airl_state", "airl_state_action", "airl_normalised_absorbing",
                                  "airl_relu", "dac"])
def test_closed_form_gradient_penalty_is_autograds(kind, fast_actor):
    """The written-out input gradient of f (or of DAC's MLP) gives autograd's double-backward
    penalty and the same gradients of the penalty with respect to every D parameter."""
    (closed, absorbing), (autograd, _) = (_discriminator_loss(kind, fast_actor, closed_form_gp=cf)
                                          for cf in (True, False))  # seeded: the same weights
    assert closed.closed_form_gp and not autograd.closed_form_gp
    batch = _disc_batch(3, 1, absorbing=absorbing)
    gp_c, grads_c = _penalty_and_grads(closed, batch)
    gp_a, grads_a = _penalty_and_grads(autograd, batch)
    assert gp_a > 0.1  # a penalty far from 0: the comparison means something
    assert torch.allclose(gp_c, gp_a, rtol=1e-5, atol=1e-6), (gp_c, gp_a)
    for gc, ga in zip(grads_c, grads_a):
        assert torch.allclose(gc, ga, rtol=1e-4, atol=1e-6)


@pytest.fixture(scope="module")
def fast_actor():
    return _agent_and_batch(sac_loss="fast")[0]


def test_discriminator_without_closed_form_falls_back_and_refuses_to_compile(fast_actor):
    """An ELU D has no written-out input gradient: the penalty takes autograd's double backward,
    and compiling its update is refused with a clear error (torch.compile cannot trace it)."""
    from airl_torchrl.imitation import DiscriminatorUpdate
    from airl_torchrl.modules import AIRLDiscriminator
    from airl_torchrl.objectives import AIRLLoss

    disc = AIRLDiscriminator(3, 1, 0.9, hidden=(8,), activation="elu")
    loss = AIRLLoss(disc, fast_actor.policy_eval, action_low=-2.0, action_high=2.0)
    assert not loss.closed_form_gp
    assert loss(_disc_batch(3, 1))["loss_gradient_penalty"] > 0
    opt = torch.optim.Adam(disc.parameters())
    with pytest.raises(ValueError, match="closed-form gradient penalty"):
        DiscriminatorUpdate(loss, opt, None, None, 16, compile=True)
    DiscriminatorUpdate(AIRLLoss(disc, fast_actor.policy_eval, gp_weight=0.0), opt, None, None, 16,
                        compile=True)  # without a penalty there is nothing to refuse


@pytest.mark.parametrize("backward", ["autograd", "manual"])
def test_compiled_discriminator_update_gives_the_eager_losses_and_parameters(eager_rng, fast_actor,
                                                                             backward):
    """Compiled (autograd's update, or the written-out gradients) against eager autograd."""
    from tensordict import TensorDict

    from airl_torchrl.imitation import DiscriminatorUpdate
    from airl_torchrl.modules import AIRLDiscriminator
    from airl_torchrl.objectives import AIRLLoss

    class Batches:  # expert and policy halves in a fixed order, for both runs
        def __init__(self, side):
            self.side, self.i = side, 0
            self.storage = self
        def sample(self, n):
            self.i += 1
            return _disc_batch(3, 1, n, seed=self.i)[self.side]
        def __getitem__(self, idx):
            return self.sample(len(idx))
        def __len__(self):
            return 1000

    runs = []
    for compile in (False, True):
        torch.manual_seed(0)
        disc = AIRLDiscriminator(3, 1, 0.9, hidden=(8, 8))
        loss = AIRLLoss(disc, fast_actor.policy_eval, action_low=-2.0, action_high=2.0,
                        policy_log_prob=fast_actor.loss.log_prob)
        update = DiscriminatorUpdate(loss, torch.optim.Adam(disc.parameters(), lr=1e-2), Batches("expert"),
                                     Batches("policy"), 16, compile=compile,
                                     backward=backward if compile else "autograd")
        p0 = torch.cat([p.detach().reshape(-1) for p in disc.parameters()])
        torch.manual_seed(5)
        outs = [update() for _ in range(3)]
        runs.append((outs, torch.cat([p.detach().reshape(-1) for p in disc.parameters()]) - p0))
    (eager, d_eager), (compiled, d_compiled) = runs
    for a, b in zip(eager, compiled):
        assert isinstance(b, TensorDict)
        for k in ("loss_discriminator", "loss_gradient_penalty", "d_expert", "d_policy"):
            assert torch.allclose(a[k], b[k], rtol=1e-4, atol=1e-5), (k, a[k], b[k])
    assert d_eager.norm() > 0 and (d_compiled - d_eager).norm() <= 1e-3 * d_eager.norm()


@pytest.mark.parametrize("algorithm", ["sac", "td3"])
def test_foreach_soft_update_is_torchrls_soft_update_to_the_bit(algorithm):
    from torchrl.objectives import SoftUpdate

    from airl_torchrl.objectives import ForeachSoftUpdate

    agent, _ = _agent_and_batch(algorithm=algorithm)
    assert isinstance(agent.target_updater, ForeachSoftUpdate)
    twin = copy.deepcopy(agent.loss)
    reference = SoftUpdate(twin, tau=agent.config.tau)
    with torch.no_grad():  # the sources away from their targets, the same in both
        for p, q in zip(agent.loss.parameters(), twin.parameters()):
            p.add_(torch.randn_like(p))
            q.copy_(p)
    for _ in range(3):
        agent.target_updater.step()
        reference.step()
    state, ref = agent.loss.state_dict(), twin.state_dict()
    targets = [k for k in state if k.startswith("target_")]
    assert targets
    for k in targets:
        assert torch.equal(state[k], ref[k]), k
    # the targets moved toward the sources, not onto them
    assert any(not torch.equal(state[k], state[k[len("target_"):]]) for k in targets)
    with pytest.raises(Exception, match="initialized"):
        fresh = ForeachSoftUpdate(copy.deepcopy(agent.loss), tau=0.005)
        fresh.initialized = False
        fresh.step()


def test_storing_update_keys_keeps_only_what_the_updates_read(tmp_path):
    from airl_torchrl.trainer import Trainer, TrainerConfig

    def run(store, sub):
        torch.manual_seed(0)
        env, eval_env = make_env("Pendulum-v1", seed=0), make_env("Pendulum-v1", seed=1)
        agent = make_agent(env, AgentConfig(hidden=(16, 16), sac_loss="fast"))
        cfg = TrainerConfig(total_steps=150, warmup_steps=100, batch_size=32, eval_every=150,
                            eval_episodes=1, progress=False, collector="direct",
                            save_buffer=False, store=store)
        trainer = Trainer(cfg, env, eval_env, agent, tmp_path / sub)
        trainer.train()
        return trainer

    lean, full = run("update_keys", "lean"), run("all", "full")
    stored = set(lean.replay_buffer.storage._storage.keys(True, True)) - {"index"}
    assert stored == {"observation", "action", ("next", "observation"), ("next", "reward"),
                      ("next", "done"), ("next", "terminated")}
    assert ("next", "step_count") in full.replay_buffer.storage._storage.keys(True, True)
    n = len(full.replay_buffer)
    assert len(lean.replay_buffer) == n == 150
    for key in stored:  # the same transitions, the same updates
        assert torch.equal(lean.replay_buffer.storage[:n][key], full.replay_buffer.storage[:n][key]), key
    for a, b in zip(lean.agent.loss.parameters(), full.agent.loss.parameters()):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match="store must be one of"):
        TrainerConfig(store="some")


def test_imitation_stores_what_the_discriminator_reads_too(tmp_path):
    from airl_torchrl.cli import compose
    from airl_torchrl.imitation import build_imitation_run

    cfg = compose("off_policy_airl", ["env.id=PointMazeLeft-v0", "trainer.store=update_keys",
                                      "trainer.total_steps=120", "trainer.warmup_steps=100",
                                      "trainer.batch_size=16", "discriminator.batch_size=16",
                                      "trainer.eval_every=120", "trainer.eval_episodes=1",
                                      "trainer.progress=false", "trainer.save_buffer=false",
                                      "logger.wandb=false", "agent.hidden=[16,16]",
                                      "discriminator.hidden=[8,8]", "demos.n_trajectories=2"])
    trainer = build_imitation_run(cfg, 0, tmp_path)
    trainer.train()
    assert trainer.phases[0][1].updates == 100  # D trained on its policy batches (one 100-step episode)
    stored = set(trainer.replay_buffer.storage._storage.keys(True, True)) - {"index"}
    assert {"observation", "action", ("next", "observation"), ("next", "terminated")} <= stored
    assert ("next", "step_count") not in stored


@pytest.mark.parametrize("native, bf16, warns", [(False, True, True), (True, True, False),
                                                  (False, False, False)])
def test_bf16_warns_on_a_cpu_that_emulates_it(monkeypatch, native, bf16, warns):
    import warnings

    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: native)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    env = make_env("Pendulum-v1", seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        make_agent(env, AgentConfig(algorithm="sac", hidden=(16, 16), bf16=bf16))
    emulated = [w for w in caught if "emulated" in str(w.message)]
    assert len(emulated) == int(warns)
    assert all(w.category is RuntimeWarning for w in emulated)
