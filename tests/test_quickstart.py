"""The README's main job at the CI budget (smoke=true): all stages run, table and plot written."""
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_quickstart_smoke_writes_its_table_and_plot(tmp_path):
    run = tmp_path / "qs"
    env = {**os.environ, "WANDB_MODE": "offline", "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    out = subprocess.run([sys.executable, str(ROOT / "recipes" / "quickstart.py"), "smoke=true",
                          "threads=1", f"run_dir={run}", "logger.wandb=false"],
                         capture_output=True, text=True, env=env, timeout=600, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    report = (run / "results.md").read_text()
    for row in ("shipped expert | PointMazeRight-v0", "off-policy AIRL | PointMazeLeft-v0",
                "AIRL policy, not retrained | PointMazeRight-v0",
                "SAC on the transferred reward | PointMazeRight-v0"):
        assert row in report and row in out.stdout
    assert "| 400 |" in report  # the smoke budget reached both stages' env steps
    png = run / "quickstart.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for stage in ("imitation", "transfer"):  # a progress bar per stage
        assert f"{stage}: 100%" in out.stderr
    assert (run / "seed_0" / "imitation" / "reward.pt").is_file()


def test_quickstart_refuses_a_given_reward(tmp_path):
    import pytest

    from airl_torchrl.cli import compose
    from airl_torchrl.quickstart import run_quickstart

    cfg = compose("quickstart", [f"run_dir={tmp_path}", "transfer.reward=some/reward.pt"])
    with pytest.raises(ValueError, match="learns its own reward"):
        run_quickstart(cfg)
    assert not any(tmp_path.iterdir())  # refused before any run folder content
