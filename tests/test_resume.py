"""Resume after a crash, with real processes: SIGKILL after the first checkpoints, a corrupt
newest checkpoint, resume, and a complete evaluation log."""
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from airl_torchrl.checkpoints import load_buffer
from airl_torchrl.io import load_checkpoint
from airl_torchrl.logger import read_eval_csv

ROOT = Path(__file__).resolve().parents[1]


def recipe(run_dir, *extra):
    return [sys.executable, str(ROOT / "recipes" / "ch3_experts.py"), "env.id=Pendulum-v1",
            "seeds=[0]", "experts.n_best=1", "trainer.total_steps=1200", "trainer.warmup_steps=200",
            "trainer.eval_every=200", "trainer.eval_episodes=1", "trainer.batch_size=32",
            "trainer.buffer_size=5000", "agent.hidden=[16,16]", "trainer.progress=false",
            "logger.wandb=false", "demos.n_trajectories=1", f"run_dir={run_dir}", *extra]


def _draws(devices):
    import random

    import numpy as np

    return ([torch.rand(3, device=d).cpu() for d in devices], np.random.rand(3), random.random())


@pytest.mark.parametrize("devices", [["cpu"], pytest.param(
    ["cpu", "cuda"], marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a GPU"))])
def test_a_checkpoints_rng_state_continues_every_generator(devices):
    """A resumed run draws what the uninterrupted run would have: torch's CPU generator,
    numpy's, Python's and, on a GPU, CUDA's (where a GPU run samples its batches)."""
    from airl_torchrl.trainer import rng_state, seed_everything, set_rng_state

    seed_everything(0)
    _draws(devices)  # CUDA is in use once something was drawn there
    state = rng_state()
    assert "torch_cuda" in state or "cuda" not in devices
    first = _draws(devices)
    seed_everything(0)  # what a resumed run does first
    set_rng_state(state)
    again = _draws(devices)
    for a, b in zip(first[0], again[0]):
        assert torch.equal(a, b)
    assert (first[1] == again[1]).all() and first[2] == again[2]


def test_killed_run_resumes_without_gaps(tmp_path):
    run = tmp_path / "run"
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    proc = subprocess.Popen(recipe(run), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    seed_dir = run / "seed_0"
    deadline = time.time() + 240
    try:
        while time.time() < deadline:  # wait for two checkpoints (so .prev exists)
            if (seed_dir / "checkpoint.pt.prev").exists() and proc.poll() is None:
                break
            time.sleep(0.2)
        else:
            pytest.fail("no checkpoint appeared")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    killed_at = load_checkpoint(seed_dir / "checkpoint.pt.prev")["env_steps"]
    # the newest checkpoint is also corrupt: resuming must fall back to the previous one. It is
    # truncated; if the kill landed between save_checkpoint's two renames (.pt -> .prev, the new
    # file -> .pt), there is no .pt and a header alone stands for it
    ckpt = seed_dir / "checkpoint.pt"
    ckpt.write_bytes(ckpt.read_bytes()[:-100] if ckpt.exists() else b"AIRLCKP1")
    out = subprocess.run(recipe(run, "resume=true"), env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert f"from checkpoint.pt.prev at env step {killed_at}" in out.stdout
    steps = [int(r["step"]) for r in read_eval_csv(seed_dir / "eval.csv")]
    assert steps == list(range(200, 1201, 200))  # no gap, no duplicate
    final = load_checkpoint(seed_dir / "checkpoint.pt")
    assert final["env_steps"] == 1200 and final["agent"]["num_updates"] >= 1000
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(5000))
    load_buffer(rb, seed_dir, final)
    assert len(rb) == 1200  # the restored buffer plus what was collected after resuming
    assert len(list(seed_dir.glob("buffer_*"))) <= 2
    assert (run / "demos" / "metadata.json").is_file()


def test_resume_without_checkpoint_starts_fresh(tmp_path):
    from airl_torchrl.experiment import build_rl_run
    from airl_torchrl.cli import compose

    cfg = compose("experts", ["env.id=Pendulum-v1", "logger.wandb=false", "agent.hidden=[8]"])
    trainer = build_rl_run(cfg, 0, tmp_path / "s")
    assert trainer.resume() is False and trainer.env_steps == 0


def test_a_resumed_run_continues_the_same_wandb_run(tmp_path, monkeypatch):
    """logger.wandb=true (offline): the run id is made once and kept in the run folder; the
    resumed run logs to the same id, so wandb continues that run instead of starting a new one."""
    from airl_torchrl.cli import main

    monkeypatch.setenv("WANDB_MODE", "offline")
    run = tmp_path / "run"
    tiny = ["env.id=Pendulum-v1", "seeds=[0]", "experts.n_best=1", "trainer.warmup_steps=100",
            "trainer.eval_every=100", "trainer.eval_episodes=1", "trainer.batch_size=32",
            "agent.hidden=[16,16]", "trainer.progress=false", "logger.wandb=true",
            "demos.n_trajectories=0", f"run_dir={run}"]
    assert main(["experts", "trainer.total_steps=200", *tiny]) == 0
    run_id = (run / "seed_0" / "wandb_id").read_text().strip()
    assert main(["experts", "trainer.total_steps=300", "resume=true", *tiny]) == 0
    assert (run / "seed_0" / "wandb_id").read_text().strip() == run_id
    runs = sorted(p.name for p in (run / "seed_0" / "wandb").glob("offline-run-*"))
    # two runs in the same second get wandb's "-1" suffix on the second folder
    same_id = re.compile(rf"offline-run-\d{{8}}_\d{{6}}-{run_id}(-\d+)?")
    assert len(runs) == 2 and all(same_id.fullmatch(name) for name in runs), runs
    assert [r["step"] for r in read_eval_csv(run / "seed_0" / "eval.csv")] == [100, 200, 300]


def test_a_sigkilled_and_resumed_run_equals_an_unbroken_one(tmp_path):
    """With ``trainer.checkpoint_ends_episode=true`` (checkpoints every 150 steps, mid-episode:
    Pendulum's episodes are 200 steps) a run SIGKILL'd after a checkpoint and resumed writes the
    unbroken run's eval.csv to the last digit."""
    opts = ("trainer.eval_every=150", "trainer.checkpoint_ends_episode=true",
            "demos.n_trajectories=0")
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    unbroken = tmp_path / "unbroken"
    out = subprocess.run(recipe(unbroken, *opts), env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    run = tmp_path / "killed"
    proc = subprocess.Popen(recipe(run, *opts), env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    ckpt = run / "seed_0" / "checkpoint.pt"
    deadline = time.time() + 240
    try:
        while time.time() < deadline and proc.poll() is None:
            try:
                if load_checkpoint(ckpt)["env_steps"] >= 450:
                    break
            except Exception:  # noqa: BLE001 - not written yet, or being replaced
                pass
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    out = subprocess.run(recipe(run, *opts, "resume=true"), env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "[resume]" in out.stdout and "at env step 1200" not in out.stdout  # it was cut short
    assert ((run / "seed_0" / "eval.csv").read_text()
            == (unbroken / "seed_0" / "eval.csv").read_text())
