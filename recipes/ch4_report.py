"""Chapter 4's report from run folders: return curves (one panel per env, one line per variant),
the critic's error against Monte-Carlo returns, and a Markdown table.

    python recipes/ch4_report.py --runs runs/doubly_robust --envs InvertedPendulum-v5 InvertedDoublePendulum-v5 \
        --out docs/img/ch4

Reads ``<runs>/<env>/<variant>/seed_*/eval.csv`` (written by recipes/ch4_doubly_robust.py with
``trainer.eval_critic=true``); writes ``<out>_return.png``, ``<out>_critic_error.png`` and
``<out>.md``. Columns of the table, across seeds: the final return (mean +- std); the std across
seeds at each evaluation, averaged over the curve; at the final evaluation, the critic's bias
E[Q(s_t, a_t) - G_t] and the std of Q - G over the evaluation episodes' states; and the std
across seeds of the critic's Q(s_0, pi(s_0)). A second table gives, per seed, the fraction of
random states near the start state where the final actor's tanh is saturated (no gradient).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from airl_torchrl.logger import read_eval_csv
from airl_torchrl.plotting import curve_stats, plot_panels


def runs_by_env(root: Path, envs: list[str]) -> dict[str, dict[str, list[Path]]]:
    panels = {}
    for env in envs:
        if not (root / env).is_dir():
            raise SystemExit(f"no runs under {root / env} (no such folder)")
        dirs = sorted((d for d in (root / env).iterdir() if d.is_dir()),
                      key=lambda d: (d.name.startswith("dr_"), d.name))  # baselines first
        variants = {d.name: sorted(d.glob("seed_*/eval.csv")) for d in dirs
                    if list(d.glob("seed_*/eval.csv"))}
        if not variants:
            raise SystemExit(f"no runs under {root / env}")
        panels[env] = variants
    return panels


def table(panels: dict[str, dict[str, list[Path]]]) -> str:
    rows = ["| env | variant | seeds | env steps | final return | std across seeds (curve mean) | "
            "critic bias E[Q - G] | std of Q - G | std across seeds of Q(s0) (MC return G0) |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for env, variants in panels.items():
        for name, paths in variants.items():
            finals = [read_eval_csv(p)[-1] for p in paths]
            col = lambda k: np.array([f[k] for f in finals], dtype=float)  # noqa: E731
            _, _, spread = curve_stats(paths, "return")
            ret, bias, err, q0, g0 = (col(k) for k in ("return", "critic_bias", "critic_error_std",
                                                         "critic_q0", "mc_return0"))
            steps = sorted({int(f["step"]) for f in finals})
            rows.append(f"| {env} | {name} | {len(paths)} | {', '.join(map(str, steps))} | "
                        f"{ret.mean():.1f} +- {ret.std():.1f} | {spread.mean():.1f} | "
                        f"{np.nanmean(bias):.2f} +- {np.nanstd(bias):.2f} | {np.nanmean(err):.2f} | "
                        f"{q0.std():.2f} ({g0.std():.2f}) |")
    return "\n".join(rows)


def actor_saturation(checkpoint: Path, n: int = 500, scale: float = 0.2) -> float:
    """Fraction of n random states ~ N(0, scale^2) near the start state at which the saved
    deterministic actor's tanh is saturated (1 - tanh^2 == 0 in float32: no gradient)."""
    import torch

    from airl_torchrl.io import load_checkpoint
    from airl_torchrl.objectives.sac_fast import mlp

    loss = load_checkpoint(checkpoint)["agent"]["loss"]
    leaves = [loss[k] for k in loss if k.startswith("actor_network_params")
              and k.endswith(("weight", "bias"))]
    layers = list(zip(leaves[0::2], leaves[1::2]))
    gen = torch.Generator().manual_seed(0)
    x = mlp(torch.randn(n, layers[0][0].shape[1], generator=gen) * scale, layers, torch.relu)
    return float(((1 - torch.tanh(x) ** 2) == 0).float().mean())


def saturation_table(panels: dict[str, dict[str, list[Path]]]) -> str:
    rows = ["| env | variant | tanh-saturated fraction of the final actor, per seed |",
            "| --- | --- | --- |"]
    for env, variants in panels.items():
        for name, paths in variants.items():
            fracs = [actor_saturation(p.parent / "checkpoint.pt") for p in paths]
            rows.append(f"| {env} | {name} | {' '.join(f'{f:.2f}' for f in fracs)} |")
    return "\n".join(rows)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", default="runs/doubly_robust", type=Path)
    p.add_argument("--envs", nargs="+", required=True)
    p.add_argument("--out", default="docs/img/ch4")
    args = p.parse_args()
    panels = runs_by_env(args.runs, args.envs)
    plot_panels(panels, f"{args.out}_return.png", column="return", ylabel="true return")
    plot_panels(panels, f"{args.out}_critic_error.png", column="critic_bias",
                ylabel="critic bias E[Q(s,a) - G] on evaluation episodes")
    md = table(panels) + "\n\n" + saturation_table(panels)
    Path(f"{args.out}.md").write_text(md + "\n")
    print(md)


if __name__ == "__main__":
    main()
