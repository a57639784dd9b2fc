"""Building blocks that recipes compose: an RL run from a config, experts and demonstrations.

Configs are nested mappings (hydra's DictConfig or plain dicts) with the sections ``env``,
``agent``, ``trainer``, ``logger`` (see ``airl_torchrl/configs/*.yaml``).
"""
from __future__ import annotations

import json
import shlex
import shutil
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import torch

from airl_torchrl.agents import (
    AgentConfig,
    OffPolicyAgent,
    agent_config_from_dict,
    load_policy,
    make_agent,
    save_policy,
)
from airl_torchrl.config_check import check_keys, config_from_dict, flag, integer
from airl_torchrl.data import collect_demonstrations, save_demonstrations
from torchrl.envs import EnvBase

from airl_torchrl.envs import check_env_id, make_env
from airl_torchrl.logger import RunLogger
from airl_torchrl.trainer import Trainer, TrainerConfig, make_replay_buffer, seed_everything


def to_dict(cfg: Any) -> dict:
    try:
        from omegaconf import DictConfig, OmegaConf

        if isinstance(cfg, DictConfig):
            return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
    except ImportError:  # pragma: no cover
        pass
    return dict(cfg)


def command_line() -> str:
    return " ".join(shlex.quote(a) for a in sys.argv)


def job_config(cfg: Any) -> Any:
    """The config a recipe runs. In a hydra multirun (``-m``) every job writes into its own
    folder, ``${hydra.sweep.dir}/<job number>``, which becomes its ``run_dir``; elsewhere (a
    single run, the CLI, a wandb agent) ``cfg`` is returned as it is."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    if not HydraConfig.initialized() or HydraConfig.get().mode != RunMode.MULTIRUN:
        return cfg
    hydra_cfg = HydraConfig.get()
    if any(o.lstrip("+~").split("=", 1)[0] == "run_dir" for o in hydra_cfg.overrides.task):
        raise ValueError("in a multirun (-m) each job's run_dir is its folder under "
                         "hydra.sweep.dir: pass hydra.sweep.dir=... instead of run_dir=...")
    return {**to_dict(cfg), "run_dir": hydra_cfg.runtime.output_dir}


RUN_MARKERS = ("summary.json", "checkpoint.pt", "eval.csv", "metadata.json")


def trainer_config(d: Mapping) -> TrainerConfig:
    return config_from_dict(TrainerConfig, d, "trainer")


def _pid_alive(pid: int) -> bool:
    import os

    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def lock_run_dir(run_dir: Path) -> None:
    """Refuse a run folder that a live process is writing (``.lock`` holds its PID)."""
    import atexit
    import os

    lock = run_dir / ".lock"
    if lock.exists():
        try:
            pid = int(lock.read_text().strip() or 0)
        except ValueError:
            pid = 0
        if pid and pid != os.getpid() and _pid_alive(pid):
            raise RuntimeError(f"run directory {run_dir} is in use by process {pid} (remove "
                               f"{lock} if that is wrong)")
    lock.write_text(str(os.getpid()))
    atexit.register(lambda: lock.unlink(missing_ok=True))


def prepare_run_dir(run_dir: str | Path, overwrite: bool, resume: bool = False) -> Path:
    """A fresh run folder, locked by this process; an existing run is never overwritten
    unless ``overwrite``, and is continued with ``resume``."""
    run_dir = Path(run_dir)
    if run_dir.exists():
        lock_run_dir(run_dir)
        if resume:
            return run_dir
    markers = [p for m in RUN_MARKERS for p in run_dir.rglob(m)] if run_dir.exists() else []
    if markers:
        if not overwrite:
            raise FileExistsError(f"run directory {run_dir} already holds a run ({markers[0]}); "
                                  "pass overwrite=true to replace it (or choose another run_dir)")
        for p in run_dir.iterdir():  # keep hydra's own log of this invocation, and the lock
            if p.suffix != ".log" and p.name != ".lock":
                shutil.rmtree(p) if p.is_dir() else p.unlink()
    run_dir.mkdir(parents=True, exist_ok=True)
    lock_run_dir(run_dir)
    return run_dir


def seeds_of(cfg: Mapping) -> list[int]:
    """``cfg.seeds`` as a list of ints (one integer is one seed)."""
    given = cfg.get("seeds", [0])
    seeds = [given] if isinstance(given, (int, str)) else given

    def integer(s):
        if isinstance(s, bool) or (isinstance(s, float) and not s.is_integer()):
            raise ValueError
        return int(s)

    try:
        seeds = [integer(s) for s in seeds]
    except (TypeError, ValueError):
        raise ValueError(f"seeds must be a list of integers, e.g. seeds=[0,1,2]; got {given!r}") from None
    if not seeds:
        raise ValueError("seeds must list at least one seed, e.g. seeds=[0]")
    return seeds


def check_device(device) -> None:
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"env.device must be a torch device such as cpu or cuda, got {device!r}") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"env.device={device}, but torch.cuda.is_available() is False on this "
                             "machine (no GPU, or a CPU build of torch); use env.device=cpu")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"env.device={device}, but this machine has "
                             f"{torch.cuda.device_count()} CUDA device(s)")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"env.device={device}, but torch.backends.mps.is_available() is False")


def validate_rl_config(cfg: Mapping) -> dict:
    """Check the env id, device, seeds, threads, agent and trainer sections before anything
    runs (clear errors)."""
    cfg = to_dict(cfg)
    check_env_id(cfg["env"]["id"])
    check_device(cfg["env"].get("device", "cpu"))
    seeds_of(cfg)
    for key in ("resume", "overwrite"):
        flag(cfg, key, False)
    check_keys(cfg["env"], ("id", "device"), "env")
    check_keys(cfg.get("logger"), ("wandb", "project", "group"), "logger")
    flag(cfg.get("logger") or {}, "wandb", True, "logger.")
    threads = cfg.get("threads", 1)
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads must be a positive integer (torch's intra-op threads), got {threads!r}")
    agent_config_from_dict(cfg["agent"])
    trainer_config(cfg["trainer"])
    return cfg


@dataclass
class RunParts:
    """What every training run is made of (the recipes add losses and phases)."""

    env_id: str
    env: EnvBase
    eval_env: EnvBase
    agent: OffPolicyAgent
    agent_cfg: AgentConfig
    trainer_cfg: TrainerConfig
    logger: RunLogger

    def replay_buffer(self):
        c = self.trainer_cfg
        return make_replay_buffer(c.buffer_size, c.batch_size, self.env.device, c.buffer)

    def checkpoint_meta(self, seed: int) -> dict:
        return {"env_id": self.env_id, "seed": seed, "agent_config": asdict(self.agent_cfg)}


def build_run_parts(cfg: Mapping, seed: int, run_dir: str | Path,
                    env_transforms: Callable[[], list] = list,
                    eval_env_transforms: Callable[[], list] | None = None) -> RunParts:
    """Seeded train/eval envs (``env_transforms()`` appended to the train env and, unless
    ``eval_env_transforms`` is given, to the eval env), agent and logger."""
    cfg = validate_rl_config(cfg)
    env_id, device = cfg["env"]["id"], cfg["env"].get("device", "cpu")
    agent_cfg = agent_config_from_dict(cfg["agent"])
    tcfg = trainer_config(cfg["trainer"])
    torch.set_num_threads(int(cfg.get("threads", 1)))
    seed_everything(seed)
    env = make_env(env_id, seed=seed, device=device, transforms=env_transforms())
    eval_env = make_env(env_id, seed=seed + 10_000, device=device,
                        transforms=(eval_env_transforms or env_transforms)())
    agent = make_agent(env, agent_cfg, device=device)
    log_cfg = cfg.get("logger", {})
    logger = RunLogger(run_dir, config={**cfg, "seed": seed, "command": command_line()},
                       use_wandb=flag(log_cfg, "wandb", True, "logger."),
                       project=log_cfg.get("project", "airl_torchrl"),
                       name=f"{Path(run_dir).parent.name}-{Path(run_dir).name}",
                       group=log_cfg.get("group"))
    return RunParts(env_id, env, eval_env, agent, agent_cfg, tcfg, logger)


def build_rl_run(cfg: Mapping, seed: int, run_dir: str | Path, **trainer_kwargs) -> Trainer:
    """Env, eval env, agent, logger and trainer for one seed of an RL run."""
    p = build_run_parts(cfg, seed, run_dir)
    return Trainer(p.trainer_cfg, p.env, p.eval_env, p.agent, run_dir, logger=p.logger,
                   replay_buffer=p.replay_buffer(), checkpoint_meta=p.checkpoint_meta(seed),
                   **trainer_kwargs)


def train_seeds(cfg: Mapping, run_dir: Path, tag: str = "rl", save_policies: bool = False) -> list[dict]:
    """Train one RL run per seed of ``cfg`` into ``run_dir/seed_<k>``; returns a result each."""
    env_id = cfg["env"]["id"]
    results = []
    for seed in seeds_of(cfg):
        trainer = build_rl_run(cfg, seed, run_dir / f"seed_{seed}")
        final = trainer.fit(resume=flag(cfg, "resume", False))
        if save_policies:
            save_policy(run_dir / f"seed_{seed}" / "expert.pt", trainer.agent, env_id, trainer.env,
                        seed=seed, eval_return=final["return"], env_steps=trainer.env_steps,
                        command=command_line())
        results.append({"seed": seed, "return": final["return"], "return_std": final["return_std"],
                        "env_steps": trainer.env_steps, "steps_per_second": trainer.steps_per_second,
                        "best_return": max(e["return"] for e in trainer.eval_history)})
        trainer.logger.close()
        print(f"[{tag}] {env_id} seed {seed}: final eval return {final['return']:.2f} "
              f"({trainer.progress_note()})")
    return results


def train_experts(cfg: Mapping) -> dict:
    """Train an expert per seed, pick the ``n_best`` by final evaluation return, roll out the
    demonstration set from them and write ``summary.json``. Returns the summary."""
    cfg = validate_rl_config(cfg)
    env_id = cfg["env"]["id"]
    seeds = seeds_of(cfg)
    check_keys(cfg["experts"], ("n_best",), "experts")
    n_best = integer(cfg["experts"], "n_best", 1, "experts.")
    if not 1 <= n_best <= len(seeds):
        raise ValueError(f"experts.n_best must be in [1, {len(seeds)}], got {n_best}")
    check_keys(cfg["demos"], ("n_trajectories", "subsample", "deterministic", "seed", "out"), "demos")
    for key, least in (("n_trajectories", 0), ("subsample", 1)):
        cfg["demos"][key] = integer(cfg["demos"], key, least, "demos.")
    flag(cfg["demos"], "deterministic", True, "demos.")
    run_dir = prepare_run_dir(cfg["run_dir"], flag(cfg, "overwrite", False),
                              flag(cfg, "resume", False))
    results = train_seeds(cfg, run_dir, tag="experts", save_policies=True)
    best = sorted(results, key=lambda r: r["return"], reverse=True)[:n_best]
    summary = {"env_id": env_id, "seeds": results, "experts": [r["seed"] for r in best],
               "command": command_line(), "config": cfg}
    dcfg = cfg["demos"]
    if int(dcfg["n_trajectories"]) > 0:
        summary["demos"] = make_demonstrations(
            env_id, [run_dir / f"seed_{r['seed']}" / "expert.pt" for r in best],
            out=dcfg.get("out") or run_dir / "demos", n_trajectories=int(dcfg["n_trajectories"]),
            subsample=int(dcfg["subsample"]), deterministic=flag(dcfg, "deterministic", True, "demos."),
            seed=int(dcfg.get("seed", 12345)),
            overwrite=flag(cfg, "overwrite", False) or flag(cfg, "resume", False))
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary


def train_variants(cfg: Mapping) -> dict:
    """Chapter 4: each of ``cfg.variants`` (a name -> agent overrides mapping) over all seeds,
    into ``run_dir/<name>/seed_<k>``; writes ``summary.json``."""
    cfg = to_dict(cfg)
    variants = cfg.pop("variants")
    only = cfg.pop("only", None)  # run a subset: only=[td3,dr_td3_q_only]
    if only:
        unknown = set(only) - set(variants)
        if unknown:
            raise ValueError(f"only= names unknown variants {sorted(unknown)}; "
                             f"known: {sorted(variants)}")
        variants = {name: variants[name] for name in only}
    configs = {name: {**cfg, "agent": {**cfg["agent"], **(over or {})}}
               for name, over in variants.items()}
    for c in configs.values():
        validate_rl_config(c)  # all variants checked before the run folder is made
    run_dir = prepare_run_dir(cfg["run_dir"], flag(cfg, "overwrite", False),
                              flag(cfg, "resume", False))
    summary = {"env_id": cfg["env"]["id"], "command": command_line(), "config": cfg,
               "variants": {name: train_seeds(c, run_dir / name, tag=name)
                            for name, c in configs.items()}}
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary


def make_demonstrations(env_id: str, expert_paths, out, n_trajectories: int, subsample: int = 1,
                        deterministic: bool = True, seed: int = 12345,
                        overwrite: bool = False) -> dict:
    """Roll out ``n_trajectories`` from the saved experts (cycled) into a dataset at ``out``."""
    env = make_env(env_id, seed=seed)
    policies = [load_policy(p, env) for p in expert_paths]
    torch.manual_seed(seed)  # stochastic actions draw from the global generator
    gen = torch.Generator().manual_seed(seed)
    data, returns = collect_demonstrations(env, policies, n_trajectories, subsample=subsample,
                                           deterministic=deterministic, generator=gen)
    meta = {"env_id": env_id, "num_trajectories": n_trajectories, "subsample": subsample,
            "deterministic_actions": deterministic, "absorbing": False,
            "expert_returns": returns,
            "expert_return_mean": sum(returns) / len(returns),
            "experts": [{"path": str(p), "seed": pol.metadata.get("seed"),
                         "eval_return": pol.metadata.get("eval_return"),
                         "env_steps": pol.metadata.get("env_steps")}
                        for p, pol in zip(expert_paths, policies)],
            "rollout_seed": seed, "command": command_line()}
    save_demonstrations(out, data, meta, overwrite=overwrite)
    t = torch.tensor(returns)
    print(f"[demos] {env_id}: {n_trajectories} trajectories, return "
          f"{t.mean():.2f} +- {t.std(unbiased=False):.2f}, {data.shape[0]} transitions -> {out}")
    return {"path": str(out), "return_mean": float(t.mean()), "return_std": float(t.std(unbiased=False)),
            "num_transitions": int(data.shape[0])}
