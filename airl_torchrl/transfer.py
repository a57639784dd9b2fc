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

import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Mapping

from airl_torchrl.agents import agent_config_from_dict, load_policy, save_policy
from airl_torchrl.artifacts import expert_path
from airl_torchrl.config_check import check_keys, flag
from airl_torchrl.envs import make_env
from airl_torchrl.evaluation import evaluate
from airl_torchrl.imitation import (
    build_imitation_run,
    check_imitation_config,
    check_reward_fits,
    expert_obs_norm,
    load_expert_data,
    load_reward_artifact,
    save_reward_artifact,
)
from airl_torchrl.io import require_file
from airl_torchrl.modules.mcp import reset_gating, set_mcp_trainable
from airl_torchrl.trainer import Trainer
from airl_torchrl.transforms import AbsorbingState, LearnedReward, RandomStartStates

INITS = ("scratch", "imitation")
TRANSFER_KEYS = {"env_id", "reward", "policy", "init", "mcp_train", "reset_gating", "random_start",
                 "random_start_max_steps", "start_policy", "agent", "trainer"}


def check_transfer_config(cfg: dict) -> None:
    t = cfg["transfer"]
    check_keys(t, TRANSFER_KEYS, "transfer")
    if t.get("init", "scratch") not in INITS:
        raise ValueError(f"transfer.init must be one of {INITS}, got {t.get('init')!r}")
    for key in ("random_start", "reset_gating"):
        flag(t, key, False, "transfer.")
    actor = {**cfg["agent"], **(t.get("agent") or {})}.get("actor", "gaussian")
    if actor != "mcp" and (t.get("mcp_train", "all") != "all" or flag(t, "reset_gating", False)):
        raise ValueError("transfer.mcp_train / transfer.reset_gating need an MCP actor "
                         "(agent.actor=mcp)")
    if t.get("init", "scratch") == "imitation" and t.get("reward") and not t.get("policy"):
        raise ValueError("transfer.init=imitation with a given transfer.reward needs the "
                         "imitation policy too (transfer.policy=...)")


def _actor_shape(agent_cfg: Mapping) -> dict:
    """What decides an actor's parameters: its kind, MCP's primitives and the widths."""
    c = agent_config_from_dict(dict(agent_cfg))
    return {"actor": c.actor, "mcp_primitives": c.mcp_primitives if c.actor == "mcp" else None,
            "hidden": list(c.hidden)}


def check_same_actor(trained: Mapping, transfer: Mapping, what: str) -> None:
    """transfer.init=imitation copies the imitation policy's weights into the transfer actor:
    both must be the same actor (Gaussian, or MCP with as many primitives, the same widths)."""
    a, b = _actor_shape(trained), _actor_shape(transfer)
    if a != b:
        raise ValueError(f"{what} is an actor with {a}; the transfer stage's agent has {b}: "
                         "set agent.actor / agent.mcp_primitives / agent.hidden (or their "
                         "transfer.agent overrides) alike")


def check_policy_fits_actor(policy_path, agent_cfg: Mapping) -> None:
    """The saved imitation policy ``policy_path`` against the transfer stage's agent."""
    from airl_torchrl.io import load_checkpoint

    check_same_actor(load_checkpoint(policy_path).get("agent_config", {}), agent_cfg,
                     f"transfer.policy {policy_path}")


def imitation_stage(cfg: dict, seed: int, stage_dir: Path) -> tuple[Path, Path, dict]:
    from airl_torchrl.experiment import command_line

    trainer = build_imitation_run(cfg, seed, stage_dir)
    final = trainer.fit(resume=flag(cfg, "resume", False))
    save_reward_artifact(stage_dir / "reward.pt", trainer)
    save_policy(stage_dir / "policy.pt", trainer.agent, cfg["env"]["id"], trainer.env, seed=seed,
                eval_return=final["return"], env_steps=trainer.env_steps, command=command_line(),
                absorbing=trainer.reward_meta["absorbing"])
    trainer.logger.close()
    return stage_dir / "reward.pt", stage_dir / "policy.pt", final


def stage_config(cfg: dict, agent: dict | None = None) -> dict:
    """The transfer stage's config: the target env, ``agent`` (default: ``agent`` with
    ``transfer.agent`` on top) and ``trainer`` with the non-null ``transfer.trainer`` on top."""
    t = cfg["transfer"]
    agent = {**cfg["agent"], **(t.get("agent") or {})} if agent is None else agent
    return {**cfg, "env": {**cfg["env"], "id": t["env_id"]}, "agent": agent,
            "trainer": {**cfg["trainer"],
                        **{k: v for k, v in (t.get("trainer") or {}).items() if v is not None}}}


def build_transfer_run(cfg: dict, seed: int, run_dir: Path, reward_path, policy_path=None) -> Trainer:
    from airl_torchrl.experiment import build_run_parts

    check_transfer_config(cfg)
    if cfg["trainer"].get("eval_critic"):
        raise ValueError("trainer.eval_critic: the critic learns the transferred reward, the "
                         "Monte-Carlo return is the env's; not comparable")
    t = cfg["transfer"]
    target, device = t["env_id"], cfg["env"].get("device", "cpu")
    reward = load_reward_artifact(reward_path)
    absorbing = reward.metadata["absorbing"]
    indicator = lambda: [AbsorbingState()] if absorbing else []  # noqa: E731  (fresh per env)
    # r_psi must fit the target env's observations (absorbing indicator included)
    check_reward_fits(reward, reward_path, make_env(target, transforms=indicator()))
    reward = reward.to(device)
    starts = []
    if flag(t, "random_start", False, "transfer."):
        start_policy = load_policy(t.get("start_policy") or expert_path(target),
                                   make_env(target, device=device), device=device)
        starts = [RandomStartStates(start_policy, max_steps=int(t.get("random_start_max_steps", 100)))]
    # agent.obs_norm=expert: the imitation stage's normalisation, by the states of the
    # demonstrations r_psi was learned from (the target env has none)
    source = reward.metadata["env_id"]
    agent_cfg = expert_obs_norm({**cfg["agent"], **(t.get("agent") or {})},
                                lambda: load_expert_data(cfg, source, make_env(source), absorbing),
                                absorbing)
    p = build_run_parts(stage_config(cfg, agent_cfg), seed, run_dir,
                        env_transforms=lambda: [*starts, *indicator(), LearnedReward(reward, frozen=True)],
                        eval_env_transforms=indicator)  # true reward, fixed start
    agent = p.agent
    if t.get("init", "scratch") == "imitation":
        if policy_path is None:
            raise ValueError("transfer.init=imitation needs an imitation policy (transfer.policy)")
        imitation = load_policy(policy_path, p.eval_env)
        check_same_actor(imitation.metadata["agent_config"], asdict(p.agent_cfg),
                         f"transfer.policy {policy_path}")
        agent.policy_eval.load_state_dict(imitation.state_dict())
    if p.agent_cfg.actor == "mcp":
        if flag(t, "reset_gating", False, "transfer."):
            reset_gating(agent.policy_eval)
        set_mcp_trainable(agent.policy_eval, t.get("mcp_train", "all"))
    trainer = Trainer(p.trainer_cfg, p.env, p.eval_env, agent, run_dir, logger=p.logger,
                      replay_buffer=p.replay_buffer(), extra_eval_rewards={"learned": reward},
                      checkpoint_meta={**p.checkpoint_meta(seed), "reward_artifact": str(reward_path),
                                       "absorbing": absorbing})
    return trainer


def run_transfer(cfg: Mapping) -> dict:
    """Imitation stage (unless ``transfer.reward`` is given) then transfer stage, per seed."""
    from airl_torchrl.experiment import (command_line, prepare_run_dir, seeds_of, to_dict,
                                         validate_rl_config)

    cfg = to_dict(cfg)
    t = cfg["transfer"]
    # all checks before the run folder is made and the imitation stage spends its budget: the
    # imitation stage's config (when it runs), the transfer stage's too
    if t.get("reward"):
        validate_rl_config(cfg)
    else:
        check_imitation_config(cfg)
    check_transfer_config(cfg)
    validate_rl_config(stage_config(cfg))
    for key in ("reward", "policy", "start_policy"):
        if t.get(key):
            require_file(t[key], f"transfer.{key}")
    if t.get("init", "scratch") == "imitation":  # the imitation policy seeds the transfer actor
        if t.get("policy"):
            check_policy_fits_actor(t["policy"], stage_config(cfg)["agent"])
        elif not t.get("reward"):  # this run's imitation stage trains it with cfg.agent
            check_same_actor(cfg["agent"], stage_config(cfg)["agent"],
                             "the imitation stage's policy (agent)")
    run_dir = prepare_run_dir(cfg["run_dir"], flag(cfg, "overwrite", False),
                              flag(cfg, "resume", False))
    target = t["env_id"]
    results = []
    for seed in seeds_of(cfg):
        seed_dir = run_dir / f"seed_{seed}"
        row = {"seed": seed}
        if t.get("reward"):
            reward_path, policy_path = Path(t["reward"]), t.get("policy")
        else:
            t0 = time.perf_counter()
            reward_path, policy_path, final = imitation_stage(cfg, seed, seed_dir / "imitation")
            row.update(imitation_return_source=final["return"],
                       imitation_env_steps=int(final.get("step", cfg["trainer"]["total_steps"])),
                       imitation_seconds=time.perf_counter() - t0)
        trainer = build_transfer_run(cfg, seed, seed_dir / "transfer", reward_path, policy_path)
        if flag(cfg, "resume", False):
            trainer.resume()
        if policy_path is not None:  # the imitation policy on the target env, not retrained
            imitation = load_policy(policy_path, trainer.eval_env)
            row["imitation_return_target"] = evaluate(trainer.eval_env, imitation,
                                                      int(cfg["trainer"]["eval_episodes"]))["return"]
        t0 = time.perf_counter()
        final = trainer.train()
        # the transferred policy as an artifact (airl-torchrl evaluate --policy ...)
        save_policy(seed_dir / "transfer" / "policy.pt", trainer.agent, target, trainer.eval_env,
                    seed=seed, eval_return=final["return"], env_steps=trainer.env_steps,
                    command=command_line(), absorbing=trainer.checkpoint_meta["absorbing"],
                    reward_artifact=str(reward_path))
        row.update({"transfer_return": final["return"], "transfer_return_learned": final["return_learned"],
                    "env_steps": trainer.env_steps, "transfer_seconds": time.perf_counter() - t0})
        trainer.logger.close()
        on_target = (f" (imitation policy on target: {row['imitation_return_target']:.2f})"
                     if "imitation_return_target" in row else "")  # no policy given: none
        print(f"[transfer] {cfg['env']['id']} -> {target} seed {seed}: true return "
              f"{final['return']:.2f}{on_target}")
        results.append(row)
    try:
        expert_env = make_env(target, seed=0)
        expert = evaluate(expert_env, load_policy(expert_path(target), expert_env), 10)["return"]
    except FileNotFoundError:
        expert = None
    summary = {"source": cfg["env"]["id"], "target": target, "expert_return_target": expert,
               "seeds": results, "command": command_line(), "config": cfg}
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary
