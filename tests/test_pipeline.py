"""The one pipeline: a default AIRL run executes the TorchRL transforms and the modules the
design names (AbsorbingState, AIRLDiscriminator.score = f), runs are reproducible by seed, and
batched envs train through the same loop."""
import csv
import json

import pytest
import torch

from airl_torchrl.cli import compose
from airl_torchrl.imitation import build_imitation_run
from airl_torchrl.modules import AIRLDiscriminator
from airl_torchrl.transforms import AbsorbingState

TINY = ["trainer.total_steps=300", "trainer.warmup_steps=200", "trainer.eval_every=150",
        "trainer.eval_episodes=1", "trainer.batch_size=32", "trainer.progress=false",
        "trainer.log_every=50", "trainer.schedule=step", "discriminator.batch_size=32",
        "discriminator.hidden=[16]", "agent.hidden=[16,16]", "demos.n_trajectories=2",
        "logger.wandb=false", "trainer.save_buffer=false"]


def run(tmp_path, name, *overrides, seed=0):
    """A tiny default off-policy AIRL run; its evaluation rows and its logged D losses."""
    run_dir = tmp_path / name
    trainer = build_imitation_run(compose("off_policy_airl", [*TINY, *overrides,
                                                              f"run_dir={run_dir}"]),
                                  seed, run_dir)
    try:
        trainer.train()
    finally:
        trainer.close()
    evals = list(csv.DictReader(open(run_dir / "eval.csv")))
    losses = [json.loads(line).get("discriminator/loss_discriminator")
              for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return evals, [x for x in losses if x is not None], trainer


def test_a_default_airl_run_executes_absorbing_state_and_the_modules_f(tmp_path, monkeypatch):
    """Patching AbsorbingState's step or the module's f changes what the default run does:
    the transform and the discriminator the run uses are those, not copies elsewhere."""
    base_evals, base_losses, _ = run(tmp_path, "base", "env.id=Hopper-v5")
    calls = {"absorbing": 0, "f": 0}
    step, score = AbsorbingState._step, AIRLDiscriminator.score

    def counted_step(self, td, next_td):
        calls["absorbing"] += 1
        return step(self, td, next_td)

    def doubled_f(self, *args):
        calls["f"] += 1
        return 2 * score(self, *args)

    monkeypatch.setattr(AbsorbingState, "_step", counted_step)
    monkeypatch.setattr(AIRLDiscriminator, "score", doubled_f)
    evals, losses, trainer = run(tmp_path, "patched", "env.id=Hopper-v5")
    assert calls["absorbing"] >= 300 and calls["f"] >= 100  # every env step; every D update
    # random Hopper steps fall: the stored data holds absorbing transitions from the transform
    stored = trainer.replay_buffer.storage[: len(trainer.replay_buffer)]
    assert (stored["next", "observation"][:, -1] == 1).any()
    assert len(losses) == len(base_losses) and losses != base_losses  # f changed D's losses


def test_the_same_seed_gives_the_same_run(tmp_path):
    """Two runs of one seed agree to the last digit (one env, and a batched env of two);
    another seed does not."""
    for extra in ([], ["env.num_envs=2"]):
        a, la, _ = run(tmp_path, f"a{len(extra)}", *extra)
        b, lb, _ = run(tmp_path, f"b{len(extra)}", *extra)
        assert a == b and la == lb
    c, _, _ = run(tmp_path, "c", seed=1)
    assert [r["return"] for r in c] != [r["return"] for r in a]


@pytest.mark.parametrize("batched", ["serial", "parallel"])
def test_a_batched_env_trains_through_the_same_loop(tmp_path, batched):
    """env.num_envs=3: the collector gives 3 transitions a batch (frames_per_batch follows),
    the buffer holds each env's own trajectories, every env step gets its updates, and the
    workers are closed at the end."""
    evals, losses, trainer = run(tmp_path, batched, "env.num_envs=3", f"env.batched={batched}",
                                 "trainer.total_steps=303")
    assert trainer.env.batch_size == (3,) and trainer.frames_per_batch == 3
    assert trainer.env_steps == 303 and int(evals[-1]["step"]) == 303
    # updates after warm-up: one D and one SAC update per env step (utd_ratio=1)
    assert trainer.agent.num_updates == 303 - 198  # the batch that crosses 200 updates too
    stored = trainer.replay_buffer.storage[: len(trainer.replay_buffer)]
    assert stored["collector", "traj_ids"].unique().numel() >= 3
    assert trainer.env.is_closed and trainer.eval_env.batch_size == ()


def test_frames_per_batch_must_fit_the_envs(tmp_path):
    from airl_torchrl.configs import ImitationRunConfig, parse_config

    with pytest.raises(ValueError, match=r"frames_per_batch \(3\) must be a multiple of env.num_envs \(2\)"):
        parse_config(ImitationRunConfig, compose("off_policy_airl", ["env.num_envs=2",
                                                                     "trainer.frames_per_batch=3"]))


def test_a_batched_env_where_one_env_is_needed_is_one_clear_error(tmp_path):
    """Evaluation, demonstration collection and the trainer's eval env take one env."""
    from airl_torchrl import make_env
    from airl_torchrl.agents import AgentConfig, make_agent
    from airl_torchrl.data import collect_demonstrations
    from airl_torchrl.evaluation import evaluate
    from airl_torchrl.trainer import Trainer, TrainerConfig

    batched = make_env("Pendulum-v1", num_envs=2)
    one = make_env("Pendulum-v1")
    actor = make_agent(one, AgentConfig(hidden=(8,))).policy_eval
    for call in (lambda: evaluate(batched, actor, 1),
                 lambda: collect_demonstrations(batched, [actor], 1),
                 lambda: Trainer(TrainerConfig(), batched, batched,
                                 make_agent(one, AgentConfig(hidden=(8,))), tmp_path)):
        with pytest.raises(ValueError, match=r"this env is batched \(batch size \(2,\)\): give it make_env"):
            call()
    if not batched.is_closed:  # a SerialEnv starts its envs on first use
        batched.close()


def test_workers_are_closed_on_an_error_and_on_ctrl_c(tmp_path):
    """fit() closes a batched env's workers whatever ends the run."""
    from airl_torchrl.experiment import fit

    for error in (KeyboardInterrupt, RuntimeError):
        trainer = build_imitation_run(compose("off_policy_airl", [
            *TINY, "env.num_envs=2", "env.batched=parallel", f"run_dir={tmp_path / error.__name__}"]),
            0, tmp_path / error.__name__)

        def interrupted():
            raise error("stop")

        trainer.phases = [("discriminator", interrupted)]
        with pytest.raises(error):
            fit(trainer, resume=False)
        assert trainer.env.is_closed and trainer.eval_env.is_closed


@pytest.mark.parametrize("method", ["airl", "dac"])
def test_the_configured_gradient_penalty_centre_reaches_the_loss(tmp_path, method):
    for center in (1.0, 0.0):
        run_dir = tmp_path / f"{method}_{center}"
        trainer = build_imitation_run(
            compose("off_policy_airl" if method == "airl" else "dac",
                    [*TINY, "env.id=PointMazeLeft-v0", f"discriminator.gp_center={center}",
                     f"run_dir={run_dir}"]), 0, run_dir)
        try:
            assert trainer.reward_loss.gp_center == center
        finally:
            trainer.close()


@pytest.mark.parametrize("frames_per_batch, n_random", [(1, 200), (64, 256)])
def test_behaviour_log_prob_stores_the_collecting_policys_density(tmp_path, frames_per_batch,
                                                                   n_random):
    """With discriminator.behaviour_log_prob the collector stores log pi of each sampled action
    under the policy that sampled it (the warm-up's uniform actions: the uniform density; the
    collector draws whole batches at random while fewer than warmup_steps frames came before
    them: 4 batches of 64 for 200), and D's policy batch carries it to the loss."""
    run_dir = tmp_path / "behaviour"
    trainer = build_imitation_run(compose("off_policy_airl", [
        *TINY, "env.id=PointMazeLeft-v0", "discriminator.behaviour_log_prob=true",
        f"trainer.frames_per_batch={frames_per_batch}", f"run_dir={run_dir}"]), 0, run_dir)
    try:
        disc_update = dict(trainer.phases)["discriminator"]
        trainer.phases = []  # no updates: the collecting policy stays the one below
        trainer.train()
        rows = trainer.replay_buffer.storage[:len(trainer.replay_buffer)]
        space = trainer.env.action_spec_unbatched.space
        uniform = -torch.log(space.high - space.low).sum()
        stored, policy_rows = rows["action_log_prob"], rows[n_random:]
        assert torch.allclose(stored[:n_random], uniform.expand(n_random))
        actor = trainer.agent.policy_eval
        dist = actor.get_dist(policy_rows.select("observation").clone())
        assert torch.allclose(stored[n_random:], dist.log_prob(policy_rows["action"]), atol=1e-4)
        assert not torch.isclose(stored[n_random:], uniform).any()
        assert "action_log_prob" in disc_update.batch()["policy"].keys()
    finally:
        trainer.close()


def test_record_log_prob_refuses_a_deterministic_policy_and_a_key_it_does_not_write():
    from airl_torchrl import make_env
    from airl_torchrl.agents import AgentConfig, make_agent
    from airl_torchrl.imitation import record_log_prob

    env = make_env("PointMazeLeft-v0")
    td3 = make_agent(env, AgentConfig(algorithm="td3", hidden=(8,)))
    with pytest.raises(ValueError, match="needs a stochastic generator"):
        record_log_prob(td3.policy_explore, "action_log_prob")
    sac = make_agent(env, AgentConfig(hidden=(8,)))
    with pytest.raises(ValueError, match="set_keys"):
        record_log_prob(sac.policy_explore, "other_log_prob")
