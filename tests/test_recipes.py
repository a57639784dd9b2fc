"""The expert recipe end to end at a tiny budget, its CLI, and its errors before training."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from airl_torchrl.cli import compose, main
from airl_torchrl.data import load_demonstrations
from airl_torchrl.envs import UnknownEnvError

ROOT = Path(__file__).resolve().parents[1]
TINY = ["trainer.total_steps=300", "trainer.warmup_steps=100", "trainer.eval_every=100",
        "trainer.eval_episodes=1", "trainer.batch_size=32", "agent.hidden=[32,32]",
        "trainer.progress=false", "logger.wandb=false", "demos.n_trajectories=2", "seeds=[0,1]",
        "experts.n_best=1"]


def test_experts_cli_trains_picks_best_and_collects(tmp_path):
    run = tmp_path / "run"
    assert main(["experts", "env.id=PointMazeLeft-v0", f"run_dir={run}", *TINY]) == 0
    summary = json.loads((run / "summary.json").read_text())
    returns = {r["seed"]: r["return"] for r in summary["seeds"]}
    assert summary["experts"] == [max(returns, key=returns.get)]
    for seed in (0, 1):
        assert (run / f"seed_{seed}" / "expert.pt").is_file()
        assert (run / f"seed_{seed}" / "eval.csv").is_file()
    demos = load_demonstrations(run / "demos")
    assert demos.metadata["num_trajectories"] == 2 and demos.num_transitions == 200
    assert demos.metadata["experts"][0]["seed"] == summary["experts"][0]
    assert "command" in demos.metadata and "torchrl" in demos.metadata["versions"]
    # a second run into the same folder is refused ...
    with pytest.raises(FileExistsError, match="overwrite=true"):
        main(["experts", "env.id=PointMazeLeft-v0", f"run_dir={run}", *TINY])
    # ... and the CLI evaluates the saved expert
    assert main(["evaluate", "--env", "PointMazeLeft-v0", "--policy",
                 str(run / "seed_0" / "expert.pt"), "--episodes", "1"]) == 0


@pytest.mark.parametrize("override, error, match", [
    ("env.id=NoSuchEnv-v9", UnknownEnvError, "PointMazeLeft-v0"),
    ("trainer.total_steps=0", ValueError, "total_steps"),
    ("trainer.batch_size=-4", ValueError, "batch_size"),
    ("agent.lr=0", ValueError, "lr must be positive"),
    ("experts.n_best=5", ValueError, "n_best"),
])
def test_bad_config_fails_before_training(tmp_path, override, error, match):
    run = tmp_path / "run"
    with pytest.raises(error, match=match):
        main(["experts", f"run_dir={run}", *TINY, override])
    assert not (run / "seed_0").exists()  # nothing ran


def test_seeds_are_a_list_of_integers():
    from airl_torchrl.configs import RunConfig, parse_config

    assert parse_config(RunConfig, {"seeds": [1, "2"]}).seeds == [1, 2]
    for bad, match in (([], "at least one seed"), ([0.5], r"seeds\[0\]: Value '0.5'"),
                       ("0,1", r"seeds: Invalid value assigned"), (None, "seeds: field 'seeds' is not Optional")):
        with pytest.raises(ValueError, match=match):
            parse_config(RunConfig, {"seeds": bad})


def test_recipe_script_runs_under_hydra(tmp_path):
    run = tmp_path / "run"
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    out = subprocess.run([sys.executable, str(ROOT / "recipes" / "ch3_experts.py"),
                          "env.id=Pendulum-v1", f"run_dir={run}", *TINY, "seeds=[0]",
                          "trainer.total_steps=200"],
                         capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "[experts] Pendulum-v1 seed 0" in out.stdout
    assert (run / "demos" / "metadata.json").is_file()


def test_experts_recipe_refuses_bad_sections_before_making_its_folder(tmp_path):
    from airl_torchrl.experiment import train_experts

    for override, says in (("+experts.n_bset=2", "unknown experts options ['n_bset']"),
                           ("demos.n_trajectories=-1", "demos.n_trajectories must be >= 0"),
                           ("demos.subsample=0", "subsample >= 1")):
        cfg = compose("experts", [f"run_dir={tmp_path / 'run'}", override])
        with pytest.raises(ValueError) as err:
            train_experts(cfg)
        assert says in str(err.value)
        assert not (tmp_path / "run").exists()


def test_quickstart_config_composes():
    cfg = compose("quickstart", [])
    assert cfg.env.id == "PointMazeLeft-v0" and cfg.transfer.env_id == "PointMazeRight-v0"
    assert list(cfg.seeds) == [0] and cfg.discriminator.method == "airl" and not cfg.smoke


def test_doubly_robust_recipe_runs_every_variant(tmp_path):
    from airl_torchrl.experiment import train_variants

    cfg = compose("doubly_robust", [f"run_dir={tmp_path}", "env.id=Pendulum-v1", "seeds=[0]",
                                    "trainer.total_steps=150", "trainer.warmup_steps=100",
                                    "trainer.eval_every=150", "trainer.eval_episodes=1",
                                    "trainer.progress=false", "logger.wandb=false",
                                    "trainer.log_every=50", "agent.hidden=[16,16]",
                                    "agent.dr_hidden=[8]"])
    summary = train_variants(cfg)
    assert set(summary["variants"]) == {"td3", "dr_td3_advantage", "dr_td3_q_only", "ddpg",
                                        "dr_ddpg_advantage", "dr_ddpg_q_only"}
    for name in summary["variants"]:
        assert (tmp_path / name / "seed_0" / "eval.csv").is_file()
    metrics = (tmp_path / "dr_ddpg_q_only" / "seed_0" / "metrics.jsonl").read_text()
    assert "loss_q_hat" in metrics and "loss_q_hat" not in (tmp_path / "ddpg" / "seed_0" / "metrics.jsonl").read_text()
