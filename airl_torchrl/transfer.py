"""Chapter 5: transfer with the learned reward (thesis 5.3).

Imitation stage (optional): off-policy AIRL on the source env (``env.id``) gives ``reward.pt``
(r_psi) and ``policy.pt``. Transfer stage, without demonstrations: the target env
(``transfer.env_id``) gets the frozen r_psi as a ``LearnedReward`` env transform, and SAC or
SAC-MCP is retrained from scratch or from the imitation policy (MCP: all parameters, or the
gating network only, optionally re-initialised), optionally from random start states given by
an expert of the target env (``RandomStartStates``; this uses knowledge of the target env).
Evaluation always reports the *true* return of the target env.
"""
from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import torch

from airl_torchrl.agents import AgentConfig, agent_config_from_dict, load_policy, save_policy
from airl_torchrl.artifacts import expert_path
from airl_torchrl.configs import TransferRunConfig, as_dict, parse_config
from airl_torchrl.envs import make_env
from airl_torchrl.evaluation import evaluate
from airl_torchrl.imitation import (
    build_imitation_run,
    check_reward_fits,
    expert_obs_norm,
    load_expert_data,
    load_reward_artifact,
    save_reward_artifact,
)
from airl_torchrl.io import load_checkpoint, require_file
from airl_torchrl.modules.mcp import reset_gating, set_mcp_trainable
from airl_torchrl.trainer import Trainer
from airl_torchrl.transforms import AbsorbingState, LearnedReward, RandomStartStates


def _actor_shape(agent: AgentConfig) -> dict:
    """What decides an actor's parameters: its kind, MCP's primitives and the widths."""
    return {"actor": agent.actor, "mcp_primitives": agent.mcp_primitives if agent.actor == "mcp" else None,
            "hidden": list(agent.hidden)}


def check_same_actor(trained: AgentConfig, transfer: AgentConfig, what: str) -> None:
    """transfer.init=imitation copies the imitation policy's weights into the transfer actor:
    both must be the same actor (Gaussian, or MCP with as many primitives, the same widths)."""
    a, b = _actor_shape(trained), _actor_shape(transfer)
    if a != b:
        raise ValueError(f"{what} is an actor with {a}; the transfer stage's agent has {b}: "
                         "set agent.actor / agent.mcp_primitives / agent.hidden (or their "
                         "transfer.agent overrides) alike")


def check_transfer_inputs(cfg: TransferRunConfig) -> None:
    """What needs files: the demonstrations (when the imitation stage runs), the given reward,
    policies and their actors (before a run folder is made and the imitation stage spends its
    budget)."""
    t, stage = cfg.transfer, cfg.stage()
    if not t.reward:
        load_expert_data(cfg.demos, cfg.env.id, cfg.absorbing)
    for key in ("reward", "policy", "start_policy"):
        if getattr(t, key):
            require_file(getattr(t, key), f"transfer.{key}")
    if t.init == "imitation":  # the imitation policy seeds the transfer actor
        if t.policy:
            saved = agent_config_from_dict(load_checkpoint(t.policy).get("agent_config", {}))
            check_same_actor(saved, stage.agent, f"transfer.policy {t.policy}")
        elif not t.reward:  # this run's imitation stage trains it with cfg.agent
            check_same_actor(cfg.agent, stage.agent, "the imitation stage's policy (agent)")


def indicator_transforms(absorbing: bool) -> list:
    """The target env's transforms for a reward learned with absorbing states (a fresh one per
    env): the indicator entry r_psi and the actor read."""
    return [AbsorbingState()] if absorbing else []


def imitation_stage(cfg: TransferRunConfig, seed: int, stage_dir: Path) -> tuple[Path, Path, dict]:
    from airl_torchrl.experiment import command_line, fit

    trainer = build_imitation_run(cfg, seed, stage_dir)
    final = fit(trainer, cfg.resume)
    save_reward_artifact(stage_dir / "reward.pt", trainer)
    save_policy(stage_dir / "policy.pt", trainer.agent, cfg.env.id, trainer.eval_env, seed=seed,
                eval_return=final["return"], env_steps=trainer.env_steps, command=command_line(),
                absorbing=trainer.reward_meta["absorbing"])
    return stage_dir / "reward.pt", stage_dir / "policy.pt", final


def build_transfer_run(cfg: TransferRunConfig, seed: int, run_dir: Path, reward_path,
                       policy_path=None) -> Trainer:
    from airl_torchrl.experiment import build_run_parts

    cfg = parse_config(TransferRunConfig, cfg)
    t, stage = cfg.transfer, cfg.stage()
    target, device = t.env_id, cfg.env.device
    reward = load_reward_artifact(reward_path)
    absorbing = reward.metadata["absorbing"]
    indicator = lambda i: indicator_transforms(absorbing)  # noqa: E731  (fresh per env)
    # r_psi must fit the target env's observations (absorbing indicator included)
    check_reward_fits(reward, reward_path, make_env(target, transforms=indicator(0)))
    reward = reward.to(device)
    start_policy = None
    if t.random_start:
        start_policy = load_policy(t.start_policy or expert_path(target),
                                   make_env(target, device=device), device=device)

    def starts(i):  # its own seeded draws: the run does not depend on what ran before it
        return ([RandomStartStates(start_policy, max_steps=t.random_start_max_steps,
                                   generator=torch.Generator().manual_seed(
                                       seed + 100_000 * i + 30_000))]
                if start_policy is not None else [])

    # agent.obs_norm=expert: the imitation stage's normalisation, by the states of the
    # demonstrations r_psi was learned from (the target env has none)
    source = reward.metadata["env_id"]
    agent = expert_obs_norm(stage.agent, lambda: load_expert_data(cfg.demos, source, absorbing),
                            absorbing)
    p = build_run_parts(dataclasses.replace(stage, agent=agent), seed, run_dir,
                        env_transforms=lambda i: [*starts(i), *indicator(i),
                                                  LearnedReward(reward, frozen=True)],
                        eval_env_transforms=indicator)  # true reward, fixed start
    agent = p.agent
    if t.init == "imitation":
        if policy_path is None:
            raise ValueError("transfer.init=imitation needs an imitation policy (transfer.policy)")
        imitation = load_policy(policy_path, p.eval_env)
        check_same_actor(agent_config_from_dict(imitation.metadata["agent_config"]), p.agent_cfg,
                         f"transfer.policy {policy_path}")
        agent.policy_eval.load_state_dict(imitation.state_dict())
    if p.agent_cfg.actor == "mcp":
        if t.reset_gating:
            reset_gating(agent.policy_eval)
        set_mcp_trainable(agent.policy_eval, t.mcp_train)
    return Trainer(p.trainer_cfg, p.env, p.eval_env, agent, run_dir, logger=p.logger,
                   replay_buffer=p.replay_buffer(), extra_eval_rewards={"learned": reward},
                   # the stage's agent and trainer are checked as such on resume
                   checkpoint_meta={**p.checkpoint_meta(seed, transfer={
                       k: v for k, v in dataclasses.asdict(t).items() if k not in ("agent", "trainer")}),
                                    "reward_artifact": str(reward_path),
                                    "absorbing": absorbing})


def policy_on_target(policy_path, target: str, absorbing: bool, seed: int, episodes: int,
                     device=None) -> float:
    """The imitation policy's true return on the target env, not retrained. On its own env
    (seeded as the transfer run's eval env) and with torch's global stream forked: building the
    actor draws from that stream, and the transfer run must train as it does without this row."""
    from airl_torchrl.experiment import EVAL_SEED_OFFSET

    env = make_env(target, seed=seed + EVAL_SEED_OFFSET, device=device,
                   transforms=indicator_transforms(absorbing))
    try:
        with torch.random.fork_rng():
            return evaluate(env, load_policy(policy_path, env), episodes)["return"]
    finally:
        env.close()


def run_transfer(cfg) -> dict:
    """Imitation stage (unless ``transfer.reward`` is given) then transfer stage, per seed."""
    from airl_torchrl.experiment import command_line, fit, job_config, run_seeds
    from airl_torchrl.run_dir import own, prepare_run_dir

    cfg = parse_config(TransferRunConfig, job_config(cfg))  # both stages checked here
    check_transfer_inputs(cfg)
    run_dir = prepare_run_dir(cfg.run_dir, cfg.overwrite, cfg.resume)
    t = cfg.transfer
    target = t.env_id

    def one_seed(seed: int, seed_dir: Path) -> dict:
        row = {}
        if t.reward:
            reward_path, policy_path = Path(t.reward), t.policy
        else:
            t0 = time.perf_counter()
            reward_path, policy_path, final = imitation_stage(cfg, seed, seed_dir / "imitation")
            row.update(imitation_return_source=final["return"],
                       imitation_env_steps=int(final.get("step", cfg.trainer.total_steps)),
                       imitation_seconds=time.perf_counter() - t0)
        trainer = build_transfer_run(cfg, seed, seed_dir / "transfer", reward_path, policy_path)
        if policy_path is not None:
            row["imitation_return_target"] = policy_on_target(
                policy_path, target, trainer.checkpoint_meta["absorbing"], seed,
                cfg.trainer.eval_episodes, cfg.env.device)
        t0 = time.perf_counter()
        final = fit(trainer, cfg.resume)
        # the transferred policy as an artifact (airl-torchrl evaluate --policy ...)
        save_policy(seed_dir / "transfer" / "policy.pt", trainer.agent, target, trainer.eval_env,
                    seed=seed, eval_return=final["return"], env_steps=trainer.env_steps,
                    command=command_line(), absorbing=trainer.checkpoint_meta["absorbing"],
                    reward_artifact=str(reward_path))
        on_target = (f" (imitation policy on target: {row['imitation_return_target']:.2f})"
                     if "imitation_return_target" in row else "")  # no policy given: none
        return {**row, "transfer_return": final["return"],
                "transfer_return_learned": final["return_learned"],
                "env_steps": trainer.env_steps, "transfer_seconds": time.perf_counter() - t0,
                "line": f"true return {final['return']:.2f}{on_target}"}

    results = run_seeds(cfg, run_dir, one_seed, "transfer", f"{cfg.env.id} -> {target}")
    try:
        expert_env = make_env(target, seed=0)
        expert = evaluate(expert_env, load_policy(expert_path(target), expert_env), 10)["return"]
    except FileNotFoundError:
        expert = None
    summary = {"source": cfg.env.id, "target": target, "expert_return_target": expert,
               "seeds": results, "command": command_line(), "config": as_dict(cfg)}
    own(run_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary
