"""Kill-at-random trials (slow: ``python -m pytest -m slow tests/test_kill_trials.py``).

Each trial SIGKILLs a real expert run (Pendulum-v1, 1,200 steps, checkpoints every 150 steps,
mid-episode, with ``trainer.checkpoint_ends_episode=true``; half the trials with the per-episode
update schedule) at a random moment, from before the
run folder exists to the demonstrations being written, then runs the same command with
``resume=true`` (without it when the kill came before the run folder was recorded, which
``resume=true`` refuses), and sometimes kills the resumed run too. Every trial must end with the
unbroken run's eval.csv to the last digit, a final checkpoint at 1,200 steps with its 1,200-row
buffer, loadable demonstrations and no temporary files.
"""
import os
import random
import signal
import subprocess
import time

import pytest

from airl_torchrl.checkpoints import Checkpoints
from airl_torchrl.data import load_demonstrations
from airl_torchrl.run_dir import MANIFEST
from tests.test_resume import recipe

OPTS = ("trainer.eval_every=150", "trainer.checkpoint_ends_episode=true")
SCHEDULES = ("step", "episode")  # odd trials update per episode (Algorithm 1's schedule)
ENV = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1"}
TRIALS = 20


def _run(cmd, kill_after: float | None = None) -> int | None:
    """Run ``cmd``; SIGKILL it after ``kill_after`` seconds. Its exit code, None when killed."""
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        proc.wait(timeout=kill_after if kill_after is not None else 300)
        return proc.returncode
    except subprocess.TimeoutExpired:
        if kill_after is None:
            raise
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        return None


@pytest.fixture(scope="module")
def unbroken(tmp_path_factory):
    """Per update schedule: the unbroken run's folder and how long it took."""
    runs = {}
    for schedule in SCHEDULES:
        run = tmp_path_factory.mktemp(f"unbroken_{schedule}") / "run"
        t0 = time.perf_counter()
        assert _run(recipe(run, *OPTS, f"trainer.schedule={schedule}")) == 0
        runs[schedule] = run, time.perf_counter() - t0
    return runs


@pytest.mark.slow
@pytest.mark.parametrize("trial", range(TRIALS))
def test_a_run_killed_at_a_random_moment_resumes_to_the_unbroken_result(trial, unbroken, tmp_path):
    schedule = SCHEDULES[trial % 2]
    reference, duration = unbroken[schedule]
    opts = (*OPTS, f"trainer.schedule={schedule}")
    rng = random.Random(trial)
    run = tmp_path / "run"
    kills = [rng.uniform(0.0, duration * 1.05)]
    if rng.random() < 0.3:  # the resumed run is killed too
        kills.append(rng.uniform(0.0, duration))
    code = _run(recipe(run, *opts), kill_after=kills[0])
    for kill in [*kills[1:], None]:
        if code == 0:
            break
        resume = ["resume=true"] if (run / MANIFEST).is_file() else []
        code = _run(recipe(run, *opts, *resume), kill_after=kill)
    assert code == 0, f"trial {trial} (kills at {kills}) ended with {code}"
    seed_dir = run / "seed_0"
    assert (seed_dir / "eval.csv").read_text() == (reference / "seed_0" / "eval.csv").read_text()
    state, _ = Checkpoints(seed_dir).latest_good()
    assert state["env_steps"] == 1200 and state["buffer_len"] == 1200
    assert load_demonstrations(run / "demos").metadata["num_trajectories"] == 1
    assert not list(run.rglob("*.tmp"))
