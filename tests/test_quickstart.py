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
    assert "Budget: imitation 400 env steps (200 random), transfer 400 (200 random)" in report
    assert ("Options the thesis did not have: discriminator.behaviour_log_prob=True (thesis: "
            "False); transfer.agent.obs_norm=expert (thesis: None). The quickstart's config sets "
            "discriminator.behaviour_log_prob and transfer.agent.obs_norm: docs/quickstart.md "
            "says why.") in out.stdout
    assert "Variants the thesis ran beside its main setting: none." in out.stdout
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


def test_the_report_names_each_option_the_thesis_did_not_have():
    """Settings that differ from the library's defaults (the thesis' settings) are named with
    both values; budgets, bookkeeping and speed-only settings are not options; a transfer-stage
    override is compared with the chapter-3 setting it replaces."""
    from airl_torchrl.cli import compose
    from airl_torchrl.configs import QuickstartRunConfig, parse_config
    from airl_torchrl.experiment import job_config
    from airl_torchrl.quickstart import options_not_in_the_thesis, thesis_variants, why_line

    def config(*overrides):  # a QuickstartRunConfig is a TransferRunConfig (plus smoke)
        return parse_config(QuickstartRunConfig, job_config(compose("quickstart", list(overrides))))

    def options(*overrides):
        return options_not_in_the_thesis(config(*overrides))

    # the quickstart's config sets two (docs/quickstart.md); these overrides give the thesis'
    thesis = ("discriminator.behaviour_log_prob=false", "transfer.agent.obs_norm=null")
    assert options() == ["discriminator.behaviour_log_prob=True (thesis: False)",
                         "transfer.agent.obs_norm=expert (thesis: None)"]
    assert why_line(options()).startswith(" The quickstart's config sets "
                                          "discriminator.behaviour_log_prob and transfer.agent.obs_norm")
    assert options(*thesis, "trainer.total_steps=999", "threads=1", "agent.fused_optimizer=false",
                   "trainer.eval_every=100", "logger.wandb=false") == []
    assert why_line(options(*thesis, "demos.start_prob=0.5")) == ""
    # a variant the thesis ran (5.3.2) is reported apart from the options it did not have
    assert thesis_variants(config()) == []
    assert options(*thesis, "transfer.random_start=true") == []
    assert thesis_variants(config("transfer.random_start=true")) == [
        "transfer.random_start=True (section 5.3.2)"]
    assert options(*thesis, "discriminator.policy_window=5000", "+transfer.agent.lr=3e-4",
                   "demos.start_prob=0.5", "discriminator.behaviour_log_prob=true") == [
        "demos.start_prob=0.5 (thesis: 0.0)", "discriminator.behaviour_log_prob=True (thesis: False)",
        "discriminator.policy_window=5000 (thesis: None)",
        "transfer.agent.lr=0.0003 (thesis: 0.001)"]
