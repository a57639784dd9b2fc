"""The README's main job: off-policy AIRL on PointMazeLeft-v0 from the shipped demonstrations,
the learned reward saved and transferred to PointMazeRight-v0, SAC retrained there with it, and
a results table (expert, imitation and transfer true returns; env steps; wall time) and a plot.

It is :func:`airl_torchrl.transfer.run_transfer` (the chapter-5 recipe) at a small budget, plus
the report. ``smoke=true`` shrinks every budget to a few hundred steps (CI checks the outputs).
"""
from __future__ import annotations

import time
from pathlib import Path

SMOKE = {"warmup_steps": 200, "total_steps": 400, "eval_every": 200, "eval_episodes": 2,
         "log_every": 200}
# settings that change how a run is recorded, where or how fast it runs, not what it computes
# (FastSACLoss and fused Adam compute SACLoss' and Adam's numbers), and the two tasks
NOT_SETTINGS = ("seeds", "threads", "run_dir", "overwrite", "resume", "smoke", "logger.",
                "trainer.progress", "trainer.eval_", "trainer.log_every", "trainer.checkpoint_",
                "trainer.save_buffer", "agent.compile", "agent.fused_optimizer", "agent.sac_loss",
                "discriminator.compile", "env.device", "env.batched", "env.id", "transfer.env_id")
# the thesis' own variants of its main setting, reported as such (not as options it did not have)
THESIS_VARIANTS = {"transfer.random_start": "section 5.3.2"}
# the options the thesis did not have that the quickstart's own config sets (docs/quickstart.md,
# "Why two options the thesis did not have", measures each)
QUICKSTART_OPTIONS = ("discriminator.behaviour_log_prob", "transfer.agent.obs_norm")
BUDGETS = ("trainer.total_steps", "trainer.warmup_steps", "transfer.trainer.total_steps",
           "transfer.trainer.warmup_steps")


def options_not_in_the_thesis(cfg) -> list[str]:
    """``key=value (thesis: value)`` for each setting of the TransferRunConfig ``cfg`` that
    differs from the library's defaults, which are the thesis' settings (with the corrections
    docs/concepts/imitation.md lists); budgets, bookkeeping and the thesis' own variants
    (:func:`thesis_variants`) aside."""
    return [f"{k}={ours} (thesis: {thesis})" for k, ours, thesis in _differences(cfg)
            if k not in THESIS_VARIANTS]


def thesis_variants(cfg) -> list[str]:
    """``key=value (section)`` for each variant the thesis itself ran that ``cfg`` uses."""
    return [f"{k}={ours} ({THESIS_VARIANTS[k]})" for k, ours, _ in _differences(cfg)
            if k in THESIS_VARIANTS]


def _differences(cfg) -> list[tuple[str, object, object]]:
    """(key, value in ``cfg``, the thesis' value) of each setting that differs."""
    from airl_torchrl.configs import TransferRunConfig, as_dict, flat

    def settings(c):  # an empty override section ({}) is no setting
        return {k: v for k, v in flat(as_dict(c)).items() if v != {}}

    thesis, ours = settings(TransferRunConfig()), settings(cfg)
    for stage in ("agent", "trainer"):  # the transfer stage's overrides: thesis = chapter 3's
        for k in ours:
            if k.startswith(f"transfer.{stage}."):
                thesis.setdefault(k, thesis.get(k.replace("transfer.", "", 1)))
    return [(k, ours.get(k), thesis.get(k)) for k in sorted(set(ours) | set(thesis))
            if ours.get(k) != thesis.get(k) and k not in BUDGETS and not k.startswith(NOT_SETTINGS)]


def why_line(options: list[str]) -> str:
    """Where the reasons are, for the options among ``options`` that the quickstart sets."""
    ours = [k for k in QUICKSTART_OPTIONS if any(o.startswith(f"{k}=") for o in options)]
    return (f" The quickstart's config sets {' and '.join(ours)}: docs/quickstart.md says why."
            if ours else "")


def budget_line(cfg) -> str:
    stage = cfg.stage().trainer
    return (f"Budget: imitation {cfg.trainer.total_steps:,} env steps ({cfg.trainer.warmup_steps:,}"
            f" random), transfer {stage.total_steps:,} ({stage.warmup_steps:,} random); the thesis"
            f" ran 10^6 imitation steps and 2x10^6 transfer steps (printed \"20^6\").")


def results_table(summary: dict) -> str:
    """Markdown: one row per stage and seed, true returns of the source and the target env."""
    src, tgt = summary["source"], summary["target"]
    rows = ["| stage | env | true return | env steps | wall time (s) |",
            "| --- | --- | --- | --- | --- |"]
    for name, env, ret in (("shipped expert", src, summary.get("expert_return_source")),
                           ("shipped expert", tgt, summary.get("expert_return_target"))):
        if ret is not None:
            rows.append(f"| {name} | {env} | {ret:.2f} | - | - |")
    for r in summary["seeds"]:
        s = f" (seed {r['seed']})" if len(summary["seeds"]) > 1 else ""
        rows.append(f"| off-policy AIRL{s} | {src} | {r['imitation_return_source']:.2f} | "
                    f"{r['imitation_env_steps']} | {r['imitation_seconds']:.0f} |")
        rows.append(f"| AIRL policy, not retrained{s} | {tgt} | {r['imitation_return_target']:.2f} | - | - |")
        rows.append(f"| SAC on the transferred reward{s} | {tgt} | {r['transfer_return']:.2f} | "
                    f"{r['env_steps']} | {r['transfer_seconds']:.0f} |")
    return "\n".join(rows)


def run_quickstart(cfg) -> dict:
    import dataclasses

    from airl_torchrl.agents import load_policy
    from airl_torchrl.artifacts import expert_path
    from airl_torchrl.configs import QuickstartRunConfig, TransferRunConfig, parse_config
    from airl_torchrl.envs import make_env
    from airl_torchrl.evaluation import evaluate
    from airl_torchrl.experiment import job_config
    from airl_torchrl.plotting import plot_curves
    from airl_torchrl.run_dir import own
    from airl_torchrl.transfer import run_transfer

    cfg = parse_config(QuickstartRunConfig, job_config(cfg))
    if cfg.transfer.reward:
        raise ValueError("the quickstart learns its own reward; to transfer a given reward.pt use "
                         "recipes/ch5_transfer.py transfer.reward=...")
    if cfg.smoke:
        stage = {"warmup_steps": SMOKE["warmup_steps"], "total_steps": SMOKE["total_steps"]}
        cfg = dataclasses.replace(
            cfg, trainer=dataclasses.replace(cfg.trainer, **SMOKE),
            transfer=dataclasses.replace(cfg.transfer, trainer={**cfg.transfer.trainer, **stage}))
    fields = {f.name for f in dataclasses.fields(TransferRunConfig)}
    cfg = TransferRunConfig(**{k: getattr(cfg, k) for k in fields})
    t0 = time.perf_counter()
    summary = run_transfer(cfg)
    src = summary["source"]
    try:
        env = make_env(src, seed=0)
        summary["expert_return_source"] = evaluate(env, load_policy(expert_path(src), env),
                                                   cfg.trainer.eval_episodes)["return"]
    except FileNotFoundError:  # no shipped expert for this source env: no row for it
        summary["expert_return_source"] = None
    run_dir = Path(cfg.run_dir)
    table = results_table(summary)
    seeds = [r["seed"] for r in summary["seeds"]]
    plot = plot_curves(
        {f"off-policy AIRL on {src}": [run_dir / f"seed_{s}" / "imitation" / "eval.csv" for s in seeds],
         f"SAC on the transferred reward, {summary['target']}":
             [run_dir / f"seed_{s}" / "transfer" / "eval.csv" for s in seeds]},
        own(run_dir / "quickstart.png"), title="Quickstart: AIRL, then transfer of r_psi",
        hlines={f"expert {summary['target']}": summary["expert_return_target"]}
        if summary.get("expert_return_target") is not None else None,
        ylabel="true return")
    wall = time.perf_counter() - t0
    options, variants = options_not_in_the_thesis(cfg), thesis_variants(cfg)
    settings = (f"{budget_line(cfg)}\nOptions the thesis did not have: "
                + ("; ".join(options) if options else "none") + "." + why_line(options)
                + "\nVariants the thesis ran beside its main setting: "
                + ("; ".join(variants) if variants else "none") + ".")
    report = f"{table}\n\n{settings}\n\nTotal wall time: {wall:.0f} s. Plot: {plot}\n"
    own(run_dir / "results.md").write_text(report)
    print("\n" + report)
    return {**summary, "table": table, "plot": str(plot), "wall_seconds": wall,
            "options_not_in_the_thesis": options, "thesis_variants": variants}
