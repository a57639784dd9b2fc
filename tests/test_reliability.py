"""What a resume reads is checked, kept and refused as docs/concepts/reliability.md promises: damaged
buffers, changed settings, logs without a checkpoint, the final state, divergence fallbacks, the
envs' generators, demonstration metadata, and the smaller cases (one test per case)."""
import json
import shutil
import warnings

import pytest
import torch

from airl_torchrl.checkpoints import LAST_GOOD, Checkpoints, load_buffer
from airl_torchrl.cli import compose, console
from airl_torchrl.data import load_demonstrations, save_demonstrations
from airl_torchrl.envs import env_rng_state
from airl_torchrl.experiment import build_rl_run
from airl_torchrl.io import CorruptFileError, load_checkpoint
from airl_torchrl.logger import read_eval_csv

BASE = ["env.id=Pendulum-v1", "logger.wandb=false", "agent.hidden=[16,16]",
        "trainer.warmup_steps=100", "trainer.eval_every=100", "trainer.eval_episodes=1",
        "trainer.batch_size=32", "trainer.buffer_size=100000", "trainer.progress=false"]


def trainer(run, *extra, total=300):
    return build_rl_run(compose("experts", [*BASE, f"trainer.total_steps={total}", *extra]), 0, run)


def train(run, *extra, total=300, resume=False):
    t = trainer(run, *extra, total=total)
    try:
        t.fit(resume=resume)
    finally:
        t.close()
    return t


def steps(run):
    return [int(r["step"]) for r in read_eval_csv(run / "eval.csv")]


def returns(t):
    return [(h["step"], h["return"]) for h in t.eval_history]


def flip(path, at=64, n=8):
    data = bytearray(path.read_bytes())
    for i in range(at, min(at + n, len(data))):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def _flip_observations(buf):
    flip(next(buf.rglob("observation.memmap")))


def _truncate_rewards(buf):
    path = next(buf.rglob("reward.memmap"))
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 20])


def _edit_stored_shape(buf):
    meta = buf / "data" / "meta.json"
    meta.write_text(meta.read_text().replace("300", "100"))


@pytest.mark.parametrize("damage", [_flip_observations, _truncate_rewards, _edit_stored_shape,
                                    shutil.rmtree], ids=["flipped", "truncated", "len", "deleted"])
def test_a_damaged_buffer_is_refused_and_the_previous_checkpoint_used_as_a_whole(tmp_path, damage):
    run = tmp_path / "run"
    train(run)  # checkpoints at 100, 200, 300: checkpoint.pt (300) and .prev (200)
    damage(run / load_checkpoint(run / "checkpoint.pt")["buffer_dir"])
    t = trainer(run, total=400)
    with pytest.warns(UserWarning, match="replay buffer .* (damaged|missing).*resuming from the previous"):
        assert t.resume()
    assert t.env_steps == 200 and len(t.replay_buffer) == 200
    t.train()
    t.close()
    assert steps(run) == [100, 200, 300, 400]
    assert len(t.replay_buffer) == 400


def test_with_both_checkpoints_damaged_resume_names_each_and_trains_nothing(tmp_path):
    run = tmp_path / "run"
    train(run)
    for name in ("checkpoint.pt", "checkpoint.pt.prev"):
        shutil.rmtree(run / load_checkpoint(run / name)["buffer_dir"])
    with pytest.raises(CorruptFileError, match="no usable checkpoint.*buffer_300.*buffer_200"):
        trainer(run, total=400).resume()


@pytest.mark.parametrize("override, says", [
    ("agent.lr=0.1", "agent.lr 0.0003 -> 0.1"),
    ("agent.hidden=[32,32]", "agent.hidden [16, 16] -> [32, 32]"),
    ("agent.algorithm=td3", "agent.algorithm 'sac' -> 'td3'"),
    ("trainer.buffer_size=5000", "trainer.buffer_size 100000 -> 5000"),
    ("trainer.batch_size=64", "trainer.batch_size 32 -> 64"),
])
def test_resume_refuses_a_changed_setting_naming_it_and_both_values(tmp_path, override, says):
    run = tmp_path / "run"
    train(run, total=200)
    with pytest.raises(ValueError, match="settings this run cannot take on") as err:
        trainer(run, override, total=400).resume()
    assert says in str(err.value)


def test_a_checkpoint_recorded_before_an_option_existed_resumes_with_its_old_value():
    from types import SimpleNamespace

    from airl_torchrl.trainer import ADDED_OPTIONS, Trainer
    key, old = next(iter(ADDED_OPTIONS.items()))  # discriminator.gp_center: 1.0
    saved = {"agent.lr": 0.001}  # recorded when the option did not exist
    same = SimpleNamespace(checkpoint_meta={"config": {"agent.lr": 0.001, key: old}})
    Trainer._check_resumable(same, saved)  # it ran with the value the option now defaults to
    other = SimpleNamespace(checkpoint_meta={"config": {"agent.lr": 0.001, key: 0.0}})
    with pytest.raises(ValueError, match=f"{key} {old!r} -> 0.0"):
        Trainer._check_resumable(other, saved)
    # a value the checkpoint did record is the one compared
    with pytest.raises(ValueError, match=f"{key} 0.0 -> {old!r}"):
        Trainer._check_resumable(same, {**saved, key: 0.0})


def test_resume_takes_on_a_longer_run_and_other_evaluation_intervals(tmp_path):
    run = tmp_path / "run"
    train(run, total=200)
    t = train(run, "trainer.eval_every=50", "trainer.eval_episodes=2", total=300, resume=True)
    assert t.cfg.eval_every == 50 and steps(run) == [100, 200, 250, 300]


def test_resume_without_a_checkpoint_empties_the_logs(tmp_path, capsys):
    run = tmp_path / "run"
    train(run, total=200)
    for p in run.glob("checkpoint*"):
        p.unlink()  # as if killed before the first checkpoint was on disk
    t = train(run, total=200, resume=True)
    assert "no checkpoint yet, starting from the beginning" in capsys.readouterr().out
    assert steps(run) == [100, 200] and t.env_steps == 200  # no duplicate rows


def test_the_final_state_is_checkpointed_and_a_finished_run_is_left_as_it_is(tmp_path):
    run = tmp_path / "run"
    train(run, total=250)  # 250 is no multiple of eval_every=100
    assert load_checkpoint(run / "checkpoint.pt")["env_steps"] == 250
    assert steps(run) == [100, 200, 250]
    before = {p.name: p.read_bytes() for p in (run / "eval.csv", run / "checkpoint.pt")}
    t = train(run, total=250, resume=True)
    assert t.progress_note().endswith("already complete")
    assert before == {p.name: p.read_bytes() for p in (run / "eval.csv", run / "checkpoint.pt")}


def test_a_last_good_checkpoint_keeps_the_buffer_of_prev(tmp_path):
    """Writing checkpoint_last_good.pt (after a divergence) deletes no buffer a checkpoint
    refers to: .prev stays usable as a whole, also in a later process."""
    run = tmp_path / "run"
    t = trainer(run)
    t.train()
    t.save(LAST_GOOD)
    t.close()
    refs = {n: load_checkpoint(run / n)["buffer_dir"]
            for n in ("checkpoint.pt", "checkpoint.pt.prev", LAST_GOOD)}
    assert all((run / b).is_dir() for b in refs.values()), refs
    flip(run / "checkpoint.pt", at=200)
    t = trainer(run, total=400)
    with pytest.warns(UserWarning, match="resuming from the previous"):
        assert t.resume() and t.env_steps == 200
    t.train()
    t.close()
    assert (run / refs[LAST_GOOD]).is_dir()  # still referred to by checkpoint_last_good.pt


def test_a_checkpoints_buffer_holds_its_rows_only(tmp_path):
    """A checkpoint writes the rows the buffer holds, not its capacity (100,000 here)."""
    run = tmp_path / "run"
    t = train(run)
    state = load_checkpoint(run / "checkpoint.pt")
    folder = run / state["buffer_dir"]
    size = sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())
    assert state["buffer_len"] == 300 and size < 100_000, size
    assert len(list(run.glob("buffer_*"))) == 2  # the checkpoint's and .prev's
    again = t.replay_buffer.__class__(storage=t.replay_buffer.storage.__class__(100000))
    load_buffer(again, run, state)
    assert torch.equal(again[:300]["observation"], t.replay_buffer[:300]["observation"])


def test_a_killed_writes_temporaries_are_removed_at_resume(tmp_path):
    run = tmp_path / "run"
    train(run, total=200)
    (run / ".buffer_300.tmp").mkdir()
    (run / ".buffer_300.tmp" / "x.memmap").write_bytes(b"0" * 1000)
    (run / ".checkpoint.pt.abc.tmp").write_bytes(b"0" * 1000)
    assert trainer(run, total=300).resume()
    assert not list(run.glob(".*.tmp"))


def test_the_envs_generators_continue_after_resume(tmp_path):
    """A resumed run's envs draw on from where the checkpoint left them (not from their seed
    again, which would replay the first episodes' start states)."""
    run = tmp_path / "run"
    train(run, total=200)
    saved = load_checkpoint(run / "checkpoint.pt")["env_rng"]
    t = trainer(run, total=300)
    fresh = t.env.reset()["observation"]  # the seeded env's first start state
    t = trainer(run, total=300)
    assert t.resume()
    assert env_rng_state(t.env) == saved["train"] and env_rng_state(t.eval_env) == saved["eval"]
    assert not torch.equal(t.env.reset()["observation"], fresh)
    t.close()


class Killed(Exception):
    pass


def killed_after_checkpoint(monkeypatch, step):
    """Trainer.save raises once it has written the checkpoint of env step ``step``: the run
    stops there as a kill right after that checkpoint would stop it."""
    from airl_torchrl.trainer import Trainer

    save = Trainer.save

    def save_then_die(self, *args, **kwargs):
        path = save(self, *args, **kwargs)
        if self.env_steps == step:
            raise Killed
        return path

    monkeypatch.setattr(Trainer, "save", save_then_die)


@pytest.mark.parametrize("schedule", ["step", "episode"])
def test_with_checkpoint_ends_episode_a_resumed_run_equals_an_unbroken_one(tmp_path, monkeypatch,
                                                                           schedule):
    """Checkpoints mid-episode (every 150 steps, Pendulum's episodes are 200): the run killed
    after the 450-step checkpoint and resumed evaluates as the unbroken run to the last digit,
    with either update schedule. (A SIGKILL'd process: tests/test_resume.py.)"""
    opts = ("trainer.eval_every=150", "trainer.checkpoint_ends_episode=true",
            f"trainer.schedule={schedule}")
    unbroken = train(tmp_path / "a", *opts, total=750)
    with monkeypatch.context() as m:
        killed_after_checkpoint(m, 450)
        with pytest.raises(Killed):
            train(tmp_path / "b", *opts, total=750)
    resumed = train(tmp_path / "b", *opts, total=750, resume=True)
    assert returns(resumed) == returns(unbroken)
    assert (tmp_path / "a" / "eval.csv").read_text() == (tmp_path / "b" / "eval.csv").read_text()


def test_without_checkpoint_ends_episode_a_resumed_run_differs_after_the_checkpoint(
        tmp_path, monkeypatch):
    """What docs/concepts/reliability.md says differs: the episode running at the checkpoint is cut at
    resume, so the runs part there (and are equal up to it)."""
    unbroken = train(tmp_path / "a", "trainer.eval_every=150", total=600)
    with monkeypatch.context() as m:
        killed_after_checkpoint(m, 300)
        with pytest.raises(Killed):
            train(tmp_path / "b", "trainer.eval_every=150", total=600)
    resumed = train(tmp_path / "b", "trainer.eval_every=150", total=600, resume=True)
    assert returns(resumed)[:2] == returns(unbroken)[:2]
    assert returns(resumed)[2:] != returns(unbroken)[2:]


def test_a_resumed_run_keeps_the_previous_checkpoints_buffer(tmp_path):
    """After a resume, .prev is still a fallback as a whole: a last-good checkpoint written
    before the next save deletes no buffer a checkpoint file refers to."""
    run = tmp_path / "run"
    train(run)
    t = trainer(run, total=400)
    assert t.resume()
    t.save(LAST_GOOD)  # as after a divergence, before any other save
    t.close()
    for name in ("checkpoint.pt", "checkpoint.pt.prev", LAST_GOOD):
        assert (run / load_checkpoint(run / name)["buffer_dir"]).is_dir(), name


def test_a_file_added_to_a_buffer_folder_is_refused(tmp_path):
    run = tmp_path / "run"
    train(run)
    buf = run / load_checkpoint(run / "checkpoint.pt")["buffer_dir"]
    (buf / "data" / "extra.memmap").write_bytes(b"0" * 64)
    with pytest.warns(UserWarning, match=r"damaged: \['data/extra.memmap'\]"):
        assert trainer(run, total=400).resume()


def test_a_refused_resume_leaves_config_json_as_it_was(tmp_path):
    run = tmp_path / "run"
    train(run, total=200)
    before = (run / "config.json").read_text()
    with pytest.raises(ValueError, match="agent.lr"):
        trainer(run, "agent.lr=0.1", total=400).resume()
    assert (run / "config.json").read_text() == before
    train(run, total=300, resume=True)  # an accepted change is recorded
    assert json.loads((run / "config.json").read_text())["trainer"]["total_steps"] == 300


def test_a_run_of_an_older_version_is_not_resumed_and_says_why(tmp_path):
    from airl_torchrl.run_dir import prepare_run_dir

    (tmp_path / "run" / "seed_0").mkdir(parents=True)  # no manifest
    with pytest.raises(ValueError, match="a run of an older version"):
        prepare_run_dir(tmp_path / "run", overwrite=False, resume=True)


def _ted(width: int, n: int = 4):
    from tensordict import TensorDict

    flag = lambda: torch.zeros(n, 1, dtype=torch.bool)  # noqa: E731
    return TensorDict({"observation": torch.zeros(n, width), "action": torch.zeros(n, 1),
                       "next": {"observation": torch.zeros(n, width), "reward": torch.zeros(n, 1),
                                "done": flag(), "terminated": flag(), "truncated": flag()}}, [n])


def _tiny_demos(path):
    return save_demonstrations(path, _ted(3), {"env_id": "Pendulum-v1", "subsample": 1})


@pytest.mark.parametrize("edit", [
    lambda m: m.update(subsample=20), lambda m: m.pop("env_id"),
    lambda m: m.update(expert_return_mean=1e6)], ids=["subsample", "env_id", "return"])
def test_an_edited_demonstration_metadata_is_refused(tmp_path, edit):
    path = _tiny_demos(tmp_path / "demos")
    meta = json.loads((path / "metadata.json").read_text())
    edit(meta)
    (path / "metadata.json").write_text(json.dumps(meta))
    with pytest.raises(CorruptFileError, match="metadata.json was edited or is corrupt"):
        load_demonstrations(path)


def test_demonstrations_without_a_metadata_checksum_load_with_a_warning(tmp_path):
    path = _tiny_demos(tmp_path / "demos")
    meta = json.loads((path / "metadata.json").read_text())
    del meta["metadata_sha256"]
    (path / "metadata.json").write_text(json.dumps(meta))
    with pytest.warns(UserWarning, match="no checksum of its own fields"):
        load_demonstrations(path)


def test_the_shipped_demonstrations_have_a_metadata_checksum():
    from airl_torchrl.artifacts import demos_path, list_artifacts

    for env_id in list_artifacts()["demos"]:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no "no checksum" warning
            load_demonstrations(demos_path(env_id))


def test_broken_log_lines_are_dropped_at_resume_naming_the_file(tmp_path):
    run = tmp_path / "run"
    train(run, total=200)
    with open(run / "metrics.jsonl", "a") as f:
        f.write("{not json}\n")
    with open(run / "eval.csv", "a") as f:
        f.write("300,-1200.5")  # a row a kill cut short
    with pytest.raises(ValueError, match=r"eval.csv.*row 4"):
        read_eval_csv(run / "eval.csv")
    with pytest.warns(UserWarning) as seen:
        train(run, total=300, resume=True)
    said = " ".join(str(w.message) for w in seen)
    assert "metrics.jsonl: line" in said and "eval.csv: its last line was cut short" in said
    assert steps(run) == [100, 200, 300]


def test_export_policy_on_a_policy_artifact_says_what_it_is(tmp_path, capsys):
    from airl_torchrl.artifacts import expert_path

    code = console(["export-policy", "--checkpoint", str(expert_path("PointMazeLeft-v0")),
                    "--out", str(tmp_path / "p.pt")])
    assert code == 2
    assert "is not a trainer checkpoint" in capsys.readouterr().err


def test_run_dir_null_is_one_line(tmp_path, capsys):
    assert console(["experts", "run_dir=null"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "run_dir" in err


def test_an_error_during_training_shows_its_traceback(tmp_path, monkeypatch):
    """A RuntimeError raised while training is a bug to see, not a wrong input."""
    from airl_torchrl.trainer import Trainer

    def broken(self):
        raise RuntimeError("a bug in an update")

    monkeypatch.setattr(Trainer, "evaluate", broken)
    with pytest.raises(RuntimeError, match="a bug in an update"):
        console(["experts", *BASE, "trainer.total_steps=200", "seeds=[0]", "experts.n_best=1",
                 "demos.n_trajectories=0", f"run_dir={tmp_path / 'run'}"])


def test_narrower_demonstrations_blame_absorbing_states_only_where_the_env_has_them():
    from airl_torchrl.data.demonstrations import DemonstrationError, from_ted
    from airl_torchrl.envs import make_env
    from airl_torchrl.transforms import AbsorbingState

    with pytest.raises(DemonstrationError) as plain:  # Pendulum's observation is 3-D
        from_ted(_ted(2), "Pendulum-v1").check_env(make_env("Pendulum-v1"))
    assert "(2,) does not match the env's (3,)" in str(plain.value)
    assert "absorbing" not in str(plain.value)
    with pytest.raises(DemonstrationError, match="the learner uses absorbing states"):
        from_ted(_ted(3), "Pendulum-v1").check_env(
            make_env("Pendulum-v1", transforms=[AbsorbingState()]))


def test_a_transforms_generator_is_saved_and_restored_with_the_env():
    """DemoStartStates' own generator (the imitation recipes seed one) is part of the env's
    generator state: restored, the env starts the same episodes again."""
    from airl_torchrl.envs import make_env, set_env_rng_state
    from airl_torchrl.transforms import DemoStartStates

    states = torch.tensor([[0.1, 0.2, 0.3], [0.3, 0.2, 0.1], [0.2, 0.2, 0.2]])
    env = make_env("PointMazeLeft-v0", seed=0, transforms=[
        DemoStartStates(states, prob=0.5, generator=torch.Generator().manual_seed(3))])
    env.reset()
    saved = env_rng_state(env)
    assert len(saved["transforms"]) == 1
    first = [env.reset()["observation"] for _ in range(6)]
    set_env_rng_state(env, saved)
    assert all(torch.equal(a, env.reset()["observation"]) for a in first)


def test_a_state_recorded_before_a_transform_had_a_generator_restores_the_rest():
    """A checkpoint of a run whose transform drew from the global stream (random starts before
    they had a seeded generator) records no transform generators: resuming keeps the
    transform's freshly seeded one and restores the env's own; another mismatch is refused."""
    from airl_torchrl.envs import make_env, set_env_rng_state
    from airl_torchrl.transforms import DemoStartStates

    states = torch.tensor([[0.1, 0.2, 0.3], [0.3, 0.2, 0.1]])
    env = make_env("PointMazeLeft-v0", seed=0, transforms=[
        DemoStartStates(states, prob=0.5, generator=torch.Generator().manual_seed(3))])
    env.reset()
    saved = env_rng_state(env)
    generator = saved["transforms"][0]
    for _ in range(3):
        env.reset()  # moves the env's generator on
    assert env_rng_state(env)["np_random"] != saved["np_random"]
    set_env_rng_state(env, {**saved, "transforms": []})
    assert env_rng_state(env)["np_random"] == saved["np_random"]
    with pytest.raises(ValueError, match="does not have the generators"):
        set_env_rng_state(env, {**saved, "transforms": [generator, generator]})
