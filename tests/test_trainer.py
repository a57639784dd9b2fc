"""The training loop: schedules, evaluation/log files, checkpoints, bad input, and learning."""
import json

import pytest
import torch
from tensordict import TensorDict

from airl_torchrl import make_env
from airl_torchrl.agents import AgentConfig, make_agent
from airl_torchrl.checkpoints import Checkpoints
from airl_torchrl.io import CorruptFileError, load_checkpoint, save_checkpoint
from airl_torchrl.logger import RunLogger, read_eval_csv
from airl_torchrl.trainer import Trainer, TrainerConfig, seed_everything


def small_trainer(tmp_path, env_id="PointMazeLeft-v0", phases=None, logger=True, **cfg):
    seed_everything(0)
    env, eval_env = make_env(env_id, seed=0), make_env(env_id, seed=1)
    agent = make_agent(env, AgentConfig(algorithm="sac", hidden=(32, 32)))
    base = dict(total_steps=300, warmup_steps=100, batch_size=32, buffer_size=1000, eval_every=100,
                eval_episodes=1, log_every=100, progress=False)
    base.update(cfg)
    log = RunLogger(tmp_path, config={"test": True}) if logger else None
    return Trainer(TrainerConfig(**base), env, eval_env, agent, tmp_path, logger=log, phases=phases)


def test_episode_schedule_runs_blocks_of_episode_length(tmp_path):
    calls = []
    phases = [("disc", lambda: calls.append("d") or TensorDict()),
              ("gen", lambda: calls.append("g") or TensorDict())]
    trainer = small_trainer(tmp_path, phases=phases, schedule="episode")
    trainer.train()
    # 3 episodes of 100 steps; updates start after the 100-step warm-up, i.e. from episode 1:
    # each episode: 100 discriminator updates, then 100 generator updates (Algorithm 1)
    assert "".join(calls) == ("d" * 100 + "g" * 100) * 3


def test_step_schedule_with_utd_ratio(tmp_path):
    calls = []
    phases = [("disc", lambda: calls.append("d") or TensorDict()),
              ("gen", lambda: calls.append("g") or TensorDict())]
    trainer = small_trainer(tmp_path, phases=phases, schedule="step", utd_ratio=0.5)
    trainer.train()
    # steps 100..300 (201 steps) after warm-up, half an update each, interleaved d, g
    assert "".join(calls) == "dg" * 100


def test_run_writes_eval_log_metrics_and_checkpoint(tmp_path):
    trainer = small_trainer(tmp_path)
    final = trainer.train()
    rows = read_eval_csv(tmp_path / "eval.csv")
    assert [r["step"] for r in rows] == [100, 200, 300]
    assert rows[-1]["return"] == pytest.approx(final["return"])
    assert all(r["length"] == 100 for r in rows)
    metrics = [json.loads(line) for line in open(tmp_path / "metrics.jsonl")]
    assert any("agent/loss_qvalue" in m for m in metrics)
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    assert state["env_steps"] == 300 and state["agent"]["num_updates"] == trainer.agent.num_updates
    assert (tmp_path / "checkpoint.pt.prev").exists()


@pytest.mark.parametrize("bad, match", [
    (dict(total_steps=0), "total_steps"),
    (dict(batch_size=-1), "batch_size"),
    (dict(eval_every=0), "eval_every"),
    (dict(warmup_steps=-5), "warmup_steps"),
    (dict(utd_ratio=0), "utd_ratio"),
    (dict(schedule="sometimes"), "schedule"),
    (dict(buffer_size=10, batch_size=256), r"buffer_size \(10\) must be at least batch_size \(256\)"),
])
def test_bad_trainer_config_is_rejected(bad, match):
    with pytest.raises(ValueError, match=match):
        TrainerConfig(**bad)


def test_a_run_with_no_update_is_warned_of():
    with pytest.warns(UserWarning, match="random steps only"):
        TrainerConfig(total_steps=300, warmup_steps=301)


def test_truncated_checkpoint_is_detected_and_previous_is_used(tmp_path):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"v": 1})
    save_checkpoint(path, {"v": 2})
    full = path.read_bytes()
    path.write_bytes(full[:-10])  # cut inside the payload: the checksum catches it
    with pytest.raises(CorruptFileError, match="truncated or corrupt"):
        load_checkpoint(path)
    path.write_bytes(full[:50])  # cut inside the header
    with pytest.raises(CorruptFileError, match="truncated"):
        load_checkpoint(path)
    with pytest.warns(UserWarning, match="resuming from the previous checkpoint"):
        state, used = Checkpoints(tmp_path).latest_good()
    assert state["v"] == 1 and used == "checkpoint.pt.prev"
    # the previous one is now the latest; the damaged one is set aside, not overwritten later
    assert load_checkpoint(path)["v"] == 1 and (tmp_path / "checkpoint.pt.corrupt").exists()
    (tmp_path / "junk.pt").write_bytes(b"hello")
    with pytest.raises(CorruptFileError, match="not an airl_torchrl checkpoint|truncated"):
        load_checkpoint(tmp_path / "junk.pt")
    with pytest.raises(CorruptFileError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")


def test_a_failed_checkpoint_write_leaves_the_last_two_as_they_were(tmp_path, monkeypatch):
    """The old checkpoint becomes .prev only once the new one is on disk: a crash while writing
    (here fsync failing) leaves checkpoint and .prev untouched, and no temporary file behind."""
    path = tmp_path / "c.pt"
    save_checkpoint(path, {"v": 1})
    save_checkpoint(path, {"v": 2})

    def broken_fsync(fd):
        raise OSError("disk full")

    monkeypatch.setattr("airl_torchrl.io.os.fsync", broken_fsync)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, {"v": 3})
    assert load_checkpoint(path)["v"] == 2
    assert load_checkpoint(tmp_path / "c.pt.prev")["v"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.pt", "c.pt.prev"]
    monkeypatch.undo()
    save_checkpoint(path, {"v": 3})
    assert load_checkpoint(path)["v"] == 3 and load_checkpoint(tmp_path / "c.pt.prev")["v"] == 2


def test_sac_learns_the_point_maze(tmp_path):
    """A short SAC run measurably beats its own untrained policy on PointMazeLeft-v0."""
    seed_everything(0)
    env, eval_env = make_env("PointMazeLeft-v0", seed=0), make_env("PointMazeLeft-v0", seed=1)
    agent = make_agent(env, AgentConfig(algorithm="sac", hidden=(64, 64), lr=1e-3))
    cfg = TrainerConfig(total_steps=2000, warmup_steps=500, batch_size=128, eval_every=500,
                        eval_episodes=2, progress=False)
    trainer = Trainer(cfg, env, eval_env, agent, tmp_path)
    before = trainer.evaluate()["return"]
    after = trainer.train()["return"]
    # untrained: about -50 (sits at distance 0.5); the goal region gives > -20
    assert after > before + 10, (before, after)


def test_same_seed_same_losses_and_first_evaluation(tmp_path):
    def run(path):
        losses = []
        trainer = small_trainer(path, logger=False, total_steps=200, eval_every=200)
        agent = trainer.agent
        trainer.phases = [("agent", lambda: losses.append(agent.update(trainer.replay_buffer.sample())) or losses[-1])]
        final = trainer.train()
        return [float(l["loss_qvalue"]) for l in losses[:20]], final["return"]

    la, ra = run(tmp_path / "a")
    lb, rb = run(tmp_path / "b")
    assert len(la) == 20 and la == lb and ra == rb


def test_non_finite_reward_stops_the_run_naming_it_and_saves_the_last_good_state(tmp_path):
    from airl_torchrl.guard import DivergenceError
    from airl_torchrl.transforms import LearnedReward

    trainer = small_trainer(tmp_path, logger=False, total_steps=300)
    calls = []

    def reward(td):  # finite at first, NaN from the 30th relabeled batch on
        calls.append(1)
        r = -td["observation"][..., :1].abs()
        return r * float("nan") if len(calls) >= 30 else r

    trainer.replay_buffer.append_transform(LearnedReward(reward))
    with pytest.raises(DivergenceError, match=r"non-finite reward in FastSACLoss at update 29 at env "
                                              r"step 129; last good state: .*checkpoint_last_good.pt"):
        trainer.train()
    state = load_checkpoint(tmp_path / "checkpoint_last_good.pt")
    assert state["agent"]["num_updates"] == 29
    assert all(torch.isfinite(p).all() for p in trainer.agent.loss.parameters())


def test_non_finite_loss_names_the_loss(tmp_path):
    from airl_torchrl.guard import DivergenceError

    trainer = small_trainer(tmp_path, logger=False)
    batch = trainer.env.rollout(40)
    batch["observation"][3, 0] = float("inf")
    with pytest.raises(DivergenceError, match="non-finite loss_(actor|qvalue) in FastSACLoss at update 0"):
        trainer.agent.update(batch)


def test_episode_schedule_counts_env_steps_not_absorbing_steps(tmp_path):
    from airl_torchrl.transforms import AbsorbingState

    seed_everything(0)
    env = make_env("Hopper-v5", seed=0, transforms=[AbsorbingState()])  # random actions fall fast
    agent = make_agent(env, AgentConfig(hidden=(16, 16)))
    calls = []
    phases = [("disc", lambda: calls.append("d") or TensorDict()),
              ("gen", lambda: calls.append("g") or TensorDict())]
    # no warm-up: every episode's block counts (the untrained actor falls within ~20-50 steps)
    cfg = TrainerConfig(total_steps=200, warmup_steps=0, batch_size=1, eval_every=10**6,
                        eval_episodes=1, progress=False, save_buffer=False, schedule="episode")
    trainer = Trainer(cfg, env, make_env("Hopper-v5", transforms=[AbsorbingState()]), agent,
                      tmp_path, phases=phases)
    trainer.train()
    data = trainer.replay_buffer[:]
    done = data["next", "done"].reshape(-1)
    real = (data["next", "step_count"] - data["next", "absorbing_count"]).reshape(-1)[done]
    assert (data["next", "absorbing_count"].reshape(-1)[done] == 1).all()  # one s_a step each
    assert "".join(calls) == "".join("d" * int(t) + "g" * int(t) for t in real)
    assert len(real) >= 3


def test_one_check_for_many_quantities_names_the_first_non_finite():
    from airl_torchrl.guard import DivergenceError, check_all_finite

    ok = {"loss_actor": torch.tensor(1.0), "gradient norm of critic": torch.tensor(3.0)}
    check_all_finite(ok, "SACLoss", 5)  # all finite: no error
    bad = {**ok, "loss_qvalue": torch.tensor(float("nan")), "loss_alpha": torch.tensor(float("inf"))}
    with pytest.raises(DivergenceError, match="non-finite loss_qvalue in SACLoss at update 5"):
        check_all_finite(bad, "SACLoss", 5)
    with pytest.raises(DivergenceError) as err:
        check_all_finite({"parameter of actor": torch.tensor(float("-inf"))}, "SACLoss", 6,
                         state_is_good=False)
    assert not err.value.state_is_good


def test_config_sections_are_type_checked_naming_the_key():
    """The schema's types hold: a float for an integer option, or a word for a number, is
    refused naming its key (OmegaConf's conversions: 10 and "10" are integers, "yes" / "no"
    are booleans); the dataclass' own value checks name the section too."""
    import numpy as np
    from omegaconf import OmegaConf

    from airl_torchrl.agents import agent_config_from_dict
    from airl_torchrl.configs import parse_config

    def trainer(values):
        return parse_config(TrainerConfig, values, "trainer.")

    assert trainer({"total_steps": "1000", "utd_ratio": 1}).total_steps == 1000
    assert trainer({"progress": "no"}).progress is False
    for values, key in (({"total_steps": 1e6}, "total_steps"), ({"eval_every": 2.5}, "eval_every"),
                        ({"checkpoint_every": "often"}, "checkpoint_every")):
        with pytest.raises(ValueError, match=rf"^trainer\.{key}: Value .* could not be converted to Integer"):
            trainer(values)
    with pytest.raises(ValueError, match=r"^trainer\.buffer_size \(10\) must be at least"):
        trainer({"buffer_size": 10, "batch_size": 20})
    # a ListConfig or an array holds a list option as well as a list does
    assert agent_config_from_dict(OmegaConf.create({"hidden": [64, 64]})).hidden == (64, 64)
    assert list(agent_config_from_dict({"obs_loc": np.zeros(2), "obs_scale": np.ones(2)}).obs_loc) == [0, 0]


def test_the_progress_bar_ends_on_the_final_evaluation(tmp_path, capsys):
    """total_steps not a multiple of eval_every: the run ends with one more evaluation, and the
    bar's last line shows it (not the evaluation before)."""
    trainer = small_trainer(tmp_path, total_steps=250, warmup_steps=50, eval_every=200,
                            progress=True)
    final = trainer.train()
    assert [e["step"] for e in trainer.eval_history] == [200, 250]
    last_line = capsys.readouterr().err.replace("\r", "\n").strip().splitlines()[-1]
    assert f"eval_return={final['return']:.2f}" in last_line, last_line


def test_the_trainer_logs_to_a_torchrl_logger_and_writes_eval_csv(tmp_path):
    """A TorchRL Logger (here CSVLogger) gets every metric the run folder's files get."""
    from torchrl.record.loggers import CSVLogger

    seed_everything(0)
    env = make_env("Pendulum-v1", seed=0)
    agent = make_agent(env, AgentConfig(hidden=(16, 16)))
    cfg = TrainerConfig(total_steps=200, warmup_steps=100, batch_size=32, eval_every=100,
                        eval_episodes=1, log_every=50, progress=False, save_buffer=False)
    csv_logger = CSVLogger("run", log_dir=str(tmp_path / "torchrl_csv"))
    trainer = Trainer(cfg, env, make_env("Pendulum-v1", seed=1), agent, tmp_path / "run",
                      logger=csv_logger)
    final = trainer.train()
    trainer.close()
    assert [r["step"] for r in read_eval_csv(tmp_path / "run" / "eval.csv")] == [100, 200]
    scalars = tmp_path / "torchrl_csv" / "run" / "scalars"
    returns = (scalars / "eval" / "return.csv").read_text().split()
    assert len(returns) == 2 and float(returns[-1].split(",")[1]) == pytest.approx(final["return"])
    assert (scalars / "agent" / "loss_qvalue.csv").is_file()
