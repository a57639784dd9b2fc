"""Building blocks that recipes compose: an RL run from a config, the seed loop, experts and
demonstrations.

A recipe's config is parsed once, at its entry (:func:`airl_torchrl.configs.parse_config`),
into the dataclasses of :mod:`airl_torchrl.configs` (sections ``env``, ``agent``,
``trainer``, ``logger``, ...); the builders here take those.
"""
from __future__ import annotations

import dataclasses
import json
import shlex
import shutil
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import torch

from torchrl.envs import EnvBase

from airl_torchrl.agents import AgentConfig, OffPolicyAgent, load_policy, make_agent, save_policy
from airl_torchrl.configs import (
    EnvConfig,
    ExpertsRunConfig,
    RunConfig,
    VariantsRunConfig,
    as_dict,
    flat,
    parse_config,
)
from airl_torchrl.data import collect_demonstrations, make_replay_buffer, save_demonstrations
from airl_torchrl.envs import make_env
from airl_torchrl.logger import RunLogger, wandb_logger
from airl_torchrl.run_dir import own, prepare_run_dir
from airl_torchrl.trainer import Trainer, TrainerConfig, seed_everything

EVAL_SEED_OFFSET = 10_000  # a run's eval env is seeded with seed + this: other starts than training's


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
    if dataclasses.is_dataclass(cfg):
        return dataclasses.replace(cfg, run_dir=hydra_cfg.runtime.output_dir)
    return {**to_dict(cfg), "run_dir": hydra_cfg.runtime.output_dir}


@dataclass
class RunParts:
    """What every training run is made of (the recipes add losses and phases)."""

    env_id: str
    env_cfg: EnvConfig
    env: EnvBase
    eval_env: EnvBase
    agent: OffPolicyAgent
    agent_cfg: AgentConfig
    trainer_cfg: TrainerConfig
    logger: RunLogger

    def replay_buffer(self):
        c = self.trainer_cfg
        return make_replay_buffer(c.buffer_size, c.batch_size, self.env.device)

    def checkpoint_meta(self, seed: int, **settings) -> dict:
        """What a checkpoint records of the run; ``config``: the settings a resumed run is
        checked against (env, agent, trainer, and the builder's own ``settings`` sections)."""
        sections = {"env": asdict(self.env_cfg), "agent": asdict(self.agent_cfg),
                    "trainer": asdict(self.trainer_cfg), **settings}
        return {"env_id": self.env_id, "seed": seed, "agent_config": asdict(self.agent_cfg),
                "config": flat(sections)}


EnvTransforms = Callable[[int], list]  # env i -> its transforms (i = 0 for one env)


def build_run_parts(cfg: RunConfig, seed: int, run_dir: str | Path,
                    env_transforms: EnvTransforms = lambda i: [],
                    eval_env_transforms: EnvTransforms | None = None) -> RunParts:
    """Seeded train and eval envs, agent and logger. The train env gets ``env_transforms(i)``
    (``env.num_envs`` envs: a batched env, env i with its own); the eval env, one env, gets
    ``eval_env_transforms(0)`` (default: ``env_transforms(0)``). The agent is sized by the eval
    env, which reads the same observations as each train env."""
    cfg = parse_config(RunConfig, cfg)
    env_cfg = cfg.env
    torch.set_num_threads(cfg.threads)
    seed_everything(seed)
    env = make_env(env_cfg.id, seed=seed, device=env_cfg.device, transforms=env_transforms,
                   num_envs=env_cfg.num_envs, batched=env_cfg.batched)
    eval_env = make_env(env_cfg.id, seed=seed + EVAL_SEED_OFFSET, device=env_cfg.device,
                        transforms=eval_env_transforms or env_transforms)
    agent = make_agent(eval_env, cfg.agent, device=env_cfg.device)
    config = {**as_dict(cfg), "seed": seed, "command": command_line()}
    Path(run_dir).mkdir(parents=True, exist_ok=True)
    loggers = [wandb_logger(run_dir, f"{Path(run_dir).parent.name}-{Path(run_dir).name}",
                            cfg.logger.project, cfg.logger.group, config)] if cfg.logger.wandb else []
    logger = RunLogger(run_dir, config=config, loggers=loggers)
    return RunParts(env_cfg.id, env_cfg, env, eval_env, agent, cfg.agent, cfg.trainer, logger)


def build_rl_run(cfg: RunConfig, seed: int, run_dir: str | Path, **trainer_kwargs) -> Trainer:
    """Env, eval env, agent, logger and trainer for one seed of an RL run."""
    p = build_run_parts(cfg, seed, run_dir)
    return Trainer(p.trainer_cfg, p.env, p.eval_env, p.agent, run_dir, logger=p.logger,
                   replay_buffer=p.replay_buffer(), checkpoint_meta=p.checkpoint_meta(seed),
                   **trainer_kwargs)


def run_seeds(cfg: RunConfig, run_dir: Path, one_seed: Callable[[int, Path], dict],
              tag: str, what: str | None = None) -> list[dict]:
    """The seed loop of every recipe: ``one_seed(seed, run_dir / f"seed_{seed}")`` for each of
    ``cfg.seeds``, in order; returns its rows, each with its seed. A row's ``line`` is printed
    as ``[tag] <what, default env.id> seed <k>: <line>``, and left out of the row."""
    rows = []
    for seed in cfg.seeds:
        try:
            row = {"seed": seed, **one_seed(seed, own(run_dir / f"seed_{seed}"))}
        except Exception as err:  # inputs were checked at the entry: this is a failure to see
            if not hasattr(err, "during_training"):
                err.during_training = True
            raise
        print(f"[{tag}] {what or cfg.env.id} seed {seed}: {row.pop('line')}")
        rows.append(row)
    return rows


def fit(trainer: Trainer, resume: bool) -> dict:
    """Train (continuing from the run folder's checkpoint when ``resume``), then close the
    trainer's envs (a batched env's workers) and logger, also on an error or Ctrl-C."""
    try:
        return trainer.fit(resume=resume)
    finally:
        trainer.close()


def train_seeds(cfg: RunConfig, run_dir: Path, tag: str = "rl", save_policies: bool = False) -> list[dict]:
    """Train one RL run per seed of ``cfg`` into ``run_dir/seed_<k>``; returns a result each."""
    env_id = cfg.env.id

    def one_seed(seed: int, seed_dir: Path) -> dict:
        trainer = build_rl_run(cfg, seed, seed_dir)
        final = fit(trainer, cfg.resume)
        if save_policies:
            save_policy(seed_dir / "expert.pt", trainer.agent, env_id, trainer.eval_env,
                        seed=seed, eval_return=final["return"], env_steps=trainer.env_steps,
                        command=command_line())
        return {"return": final["return"], "return_std": final["return_std"],
                "env_steps": trainer.env_steps, "steps_per_second": trainer.steps_per_second,
                "best_return": max(e["return"] for e in trainer.eval_history),
                "line": f"final eval return {final['return']:.2f} ({trainer.progress_note()})"}

    return run_seeds(cfg, run_dir, one_seed, tag)


def train_experts(cfg) -> dict:
    """Train an expert per seed, pick the ``n_best`` by final evaluation return, roll out the
    demonstration set from them and write ``summary.json``. Returns the summary."""
    cfg = parse_config(ExpertsRunConfig, job_config(cfg))
    env_id = cfg.env.id
    run_dir = prepare_run_dir(cfg.run_dir, cfg.overwrite, cfg.resume)
    results = train_seeds(cfg, run_dir, tag="experts", save_policies=True)
    best = sorted(results, key=lambda r: r["return"], reverse=True)[:cfg.experts.n_best]
    summary = {"env_id": env_id, "seeds": results, "experts": [r["seed"] for r in best],
               "command": command_line(), "config": as_dict(cfg)}
    d = cfg.demos
    if d.n_trajectories > 0:
        summary["demos"] = make_demonstrations(
            env_id, [run_dir / f"seed_{r['seed']}" / "expert.pt" for r in best],
            out=d.out or own(run_dir / "demos"), n_trajectories=d.n_trajectories,
            subsample=d.subsample, deterministic=d.deterministic, seed=d.seed,
            overwrite=cfg.overwrite or cfg.resume)
    own(run_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary


def train_variants(cfg) -> dict:
    """Chapter 4: each of ``cfg.variants`` (a name -> agent overrides mapping; ``only``: a
    subset) over all seeds, into ``run_dir/<name>/seed_<k>``; writes ``summary.json``."""
    cfg = parse_config(VariantsRunConfig, job_config(cfg))
    runs = cfg.variant_runs()  # every variant checked before the run folder is made
    run_dir = prepare_run_dir(cfg.run_dir, cfg.overwrite, cfg.resume)
    summary = {"env_id": cfg.env.id, "command": command_line(), "config": as_dict(cfg),
               "variants": {name: train_seeds(c, own(run_dir / name), tag=name)
                            for name, c in runs.items()}}
    own(run_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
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
    summary = demos_summary(out, returns, int(data.shape[0]))
    print(f"[demos] {env_id}: {n_trajectories} trajectories, return "
          f"{summary['return_mean']:.2f} +- {summary['return_std']:.2f}, {data.shape[0]} "
          f"transitions -> {out}")
    return summary


def demos_summary(path, returns, num_transitions: int) -> dict:
    """What a run's summary (and a shipped expert's provenance) says of a demonstration set."""
    t = torch.tensor(returns)
    return {"path": str(path), "return_mean": float(t.mean()),
            "return_std": float(t.std(unbiased=False)), "num_transitions": num_transitions}
