"""Every speed-up of docs/performance.md gives the plain path's numbers on a fixed batch
(within bf16's tolerance where bf16 is used). No timing here: timing is the benchmark's job."""
import copy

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


def test_compiled_update_gives_the_eager_losses_and_parameters(monkeypatch):
    import torch._inductor.config as inductor_config

    # compiled code draws SAC's action noise from its own RNG unless told to use eager's
    monkeypatch.setattr(inductor_config, "fallback_random", True)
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
