"""Every recipe config runs a few hundred steps; a hydra multirun writes one run folder per job;
the launcher configs compose; every wandb sweep file's parameters are valid recipe overrides."""
import csv
import importlib.util
import itertools
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from airl_torchrl.cli import compose, config_names
from airl_torchrl.configs import parse_composed

ROOT = Path(__file__).resolve().parents[1]
OWNED_ELSEWHERE = {"quickstart"}  # the README's main job, tested with it
# tiny budgets, applied to the keys a config has
TINY = {"trainer.total_steps": 200, "trainer.warmup_steps": 100, "trainer.eval_every": 100,
        "trainer.eval_episodes": 1, "trainer.batch_size": 32, "trainer.log_every": 100,
        "trainer.progress": "false", "agent.hidden": "[16,16]", "agent.dr_hidden": "[8]",
        "discriminator.batch_size": 32, "discriminator.hidden": "[16]",
        "demos.n_trajectories": 2, "experts.n_best": 1, "only": "[td3,dr_td3_q_only]",
        "logger.wandb": "false", "threads": 1, "seeds": "[0]"}


def recipes() -> dict[str, Path]:
    """config name -> the recipe script whose hydra app uses it."""
    found = {}
    for script in sorted((ROOT / "recipes").glob("*.py")):
        m = re.search(r'hydra_main\(config_name="(\w+)"', script.read_text())
        if m:
            found[m.group(1)] = script
    return found


def tiny_overrides(config_name: str, run_dir) -> list[str]:
    cfg = compose(config_name, [])
    present = lambda key: key.split(".")[0] in cfg and (  # noqa: E731
        "." not in key or key.split(".", 1)[1] in cfg[key.split(".")[0]])
    return [f"{k}={v}" for k, v in TINY.items() if present(k)] + [f"run_dir={run_dir}"]


def load_recipe(script: Path):
    spec = importlib.util.spec_from_file_location(script.stem, script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("config_name", [c for c in config_names() if c not in OWNED_ELSEWHERE])
def test_every_config_has_a_recipe_that_runs_a_few_hundred_steps(config_name, tmp_path):
    script = recipes().get(config_name)
    assert script is not None, f"no recipe in recipes/ uses config {config_name!r}"
    run_dir = tmp_path / "run"
    # hydra.main passes a given config straight to the recipe's body
    load_recipe(script).main(compose(config_name, tiny_overrides(config_name, run_dir)))
    curves = sorted(run_dir.rglob("eval.csv"))
    assert curves and (run_dir / "summary.json").is_file()
    for curve in curves:
        rows = list(csv.DictReader(open(curve)))
        assert rows and int(rows[-1]["step"]) == 200, curve


def test_multirun_writes_one_run_folder_with_an_eval_curve_per_seed(tmp_path):
    """The default launcher (local processes, joblib) where its plugin is installed."""
    pytest.importorskip("hydra_plugins.hydra_joblib_launcher")
    sweep = tmp_path / "sweep"
    overrides = [o for o in tiny_overrides("off_policy_airl", "unused")
                 if not o.startswith(("seeds=", "run_dir="))]
    out = subprocess.run([sys.executable, str(recipes()["off_policy_airl"]), "-m", "seeds=[0],[1]",
                          f"hydra.sweep.dir={sweep}", "hydra.launcher.n_jobs=2", *overrides],
                         capture_output=True, text=True, timeout=300,
                         env={**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"})
    assert out.returncode == 0, out.stderr[-3000:]
    assert "JoblibLauncher" in out.stderr + out.stdout or "Joblib.Parallel" in out.stderr + out.stdout
    for job, seed in ((0, 0), (1, 1)):
        rows = list(csv.DictReader(open(sweep / str(job) / f"seed_{seed}" / "eval.csv")))
        assert int(rows[-1]["step"]) == 200
        assert (sweep / str(job) / "summary.json").is_file()


def test_multirun_refuses_run_dir(tmp_path):
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode
    from omegaconf import OmegaConf

    from airl_torchrl.experiment import job_config

    cfg = compose("off_policy_airl", [f"run_dir={tmp_path}"])
    assert job_config(cfg) is cfg  # outside a multirun: unchanged
    hydra_cfg = OmegaConf.create({"hydra": {"mode": RunMode.MULTIRUN, "runtime": {"output_dir": str(tmp_path / "0")},
                                            "overrides": {"task": ["seeds=[1]"]}}})
    HydraConfig.instance().cfg = hydra_cfg
    try:
        assert job_config(cfg)["run_dir"] == str(tmp_path / "0")
        hydra_cfg.hydra.overrides.task.append(f"run_dir={tmp_path}")
        with pytest.raises(ValueError, match="hydra.sweep.dir"):
            job_config(cfg)
    finally:
        HydraConfig.instance().cfg = None


@pytest.mark.parametrize("launcher, target", [("local", "JoblibLauncher"), ("slurm", "SlurmLauncher"),
                                              ("basic", "BasicLauncher")])
def test_launcher_configs_compose(launcher, target):
    if launcher == "slurm":
        pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module

    with initialize_config_module(config_module="airl_torchrl.configs", version_base="1.3"):
        for name in ("off_policy_airl", "dac", "transfer", "experts", "doubly_robust"):
            cfg = hydra_compose(name, [f"hydra/launcher={launcher}"], return_hydra_config=True)
            assert cfg.hydra.launcher._target_.endswith(target)
        assert hydra_compose("dac", [], return_hydra_config=True).hydra.launcher._target_.endswith(
            "JoblibLauncher")  # the default


# ---------------------------------------------------------------------------- wandb sweep files
SWEEPS = sorted((ROOT / "sweeps").glob("*.yaml"))


def sweep_runs(spec: dict) -> list[list[str]]:
    """The hydra overrides of every run of a grid sweep, as wandb's agent writes
    ``${args_no_hyphens}``."""
    from wandb.sdk.launch.sweeps.utils import create_sweep_command_args

    params = spec["parameters"]
    for name, p in params.items():
        assert set(p) in ({"value"}, {"values"}), f"{name}: grid sweeps take value or values"
    grid = [[(k, v) for v in (p["values"] if "values" in p else [p["value"]])] for k, p in params.items()]
    return [create_sweep_command_args({"args": {k: {"value": v} for k, v in combo}})["args_no_hyphens"]
            for combo in itertools.product(*grid)]


def test_there_is_a_sweep_file_per_chapter():
    assert {p.name.split("_")[0] for p in SWEEPS} >= {"ch3", "ch4", "ch5"}


@pytest.mark.parametrize("path", SWEEPS, ids=[p.stem for p in SWEEPS])
def test_sweep_file_parameters_are_valid_overrides_of_its_recipe(path, monkeypatch):
    spec = yaml.safe_load(path.read_text())
    assert spec["method"] == "grid" and spec["metric"]["name"] == "eval/return"
    assert "${program}" in spec["command"] and "${args_no_hyphens}" in spec["command"]
    script = ROOT / spec["program"]
    config_name = next(c for c, s in recipes().items() if s == script)
    monkeypatch.setenv("WANDB_RUN_ID", "abc123")  # what the agent sets for each run
    runs = sweep_runs(spec)
    assert len(runs) == len({tuple(r) for r in runs}) > 1
    for overrides in runs:
        cfg = parse_composed(compose(config_name, overrides))  # checked as the recipe checks it
        assert cfg.run_dir.endswith(f"{path.stem}/abc123")
        assert len(cfg.seeds) == 1  # one wandb run per process
        if hasattr(cfg, "transfer"):
            assert Path(cfg.transfer.reward or ROOT).exists()
        if hasattr(cfg, "variants"):
            assert set(cfg.only) <= set(cfg.variants)


def test_wandb_is_offline_by_default_and_online_under_a_sweep_agent(monkeypatch):
    from airl_torchrl.logger import wandb_mode

    monkeypatch.delenv("WANDB_MODE", raising=False)
    monkeypatch.delenv("WANDB_SWEEP_ID", raising=False)
    assert wandb_mode() == "offline"
    monkeypatch.setenv("WANDB_SWEEP_ID", "abc123")  # set by `wandb agent` for its runs
    assert wandb_mode() == "online"
    monkeypatch.setenv("WANDB_MODE", "offline")
    assert wandb_mode() == "offline"


# ------------------------------------------------------------------ multiruns from the package
def cli_multirun(tmp_path, *extra):
    """``airl-torchrl imitate -m`` (the installed package's hydra app) over two seeds."""
    sweep = tmp_path / "sweep"
    overrides = [o for o in tiny_overrides("off_policy_airl", "unused")
                 if not o.startswith(("seeds=", "run_dir="))]
    out = subprocess.run([sys.executable, "-m", "airl_torchrl.cli", "imitate", "-m", "seeds=[0],[1]",
                          f"hydra.sweep.dir={sweep}", *extra, *overrides],
                         capture_output=True, text=True, timeout=600, cwd=tmp_path,
                         env={**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"})
    assert out.returncode == 0, out.stderr[-3000:]
    for job, seed in ((0, 0), (1, 1)):
        rows = list(csv.DictReader(open(sweep / str(job) / f"seed_{seed}" / "eval.csv")))
        assert int(rows[-1]["step"]) == 200
        assert (sweep / str(job) / "summary.json").is_file()
    return out


def test_the_cli_runs_a_multirun_with_the_default_launcher(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_joblib_launcher")
    cli_multirun(tmp_path, "hydra.launcher.n_jobs=2")


def test_the_cli_runs_a_multirun_through_submitit(tmp_path):
    """The Slurm engine's plugin (hydra-submitit-launcher) with submitit's local executor: the
    jobs run as submitit jobs (their logs in the sweep's .submitit folder)."""
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    cli_multirun(tmp_path, "hydra/launcher=submitit_local", "hydra.launcher.timeout_min=10",
                 "hydra.launcher.cpus_per_task=1")
    assert list((tmp_path / "sweep" / ".submitit").rglob("*_log.out"))


def test_a_missing_launcher_plugin_is_one_line_naming_the_extra(monkeypatch, capsys, tmp_path):
    import importlib.util

    from airl_torchrl.cli import console

    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name.startswith("hydra_plugins") else find_spec(name, *a))
    for launcher, package in ((None, "hydra-joblib-launcher"), ("slurm", "hydra-submitit-launcher")):
        extra = [f"hydra/launcher={launcher}"] if launcher else []
        assert console(["imitate", "-m", "seeds=[0],[1]", *extra]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"needs {package}" in err and 'airl-torchrl[sweeps]' in err
    # the recipes' own -m says the same
    monkeypatch.setattr(sys, "argv", ["ch3_off_policy_airl.py", "-m", "seeds=[0],[1]"])
    with pytest.raises(SystemExit, match="needs hydra-joblib-launcher"):
        load_recipe(recipes()["off_policy_airl"]).main()
