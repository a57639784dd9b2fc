"""Plots of evaluation curves: mean +- std over seeds of a column of ``eval.csv`` against env
steps, one line per method (the thesis' kind of figure)."""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from airl_torchrl.logger import read_eval_csv


def curve_stats(paths: Sequence[str | os.PathLike], column: str = "return"):
    """Steps common to all runs, mean and std of ``column`` across runs at those steps."""
    runs = [read_eval_csv(p) for p in paths]
    if not runs or any(not r for r in runs):
        raise ValueError(f"no evaluation rows in {list(paths)}")
    for path, r in zip(paths, runs):
        if column not in r[0]:
            raise ValueError(f"{path} has no column {column!r}; it has: {', '.join(r[0])}")
    steps = sorted(set.intersection(*[{row["step"] for row in r} for r in runs]))
    values = np.array([[next(row[column] for row in r if row["step"] == s) for s in steps]
                       for r in runs])
    return np.array(steps), values.mean(0), values.std(0)


def plot_curves(methods: Mapping[str, Sequence[str | os.PathLike]], out: str | os.PathLike,
                title: str = "", column: str = "return", hlines: Mapping[str, float] | None = None,
                ylabel: str | None = None) -> Path:
    """One line (mean) and band (+- std) per method; optional horizontal reference lines."""
    return plot_panels({title: methods}, out, column, {title: hlines or {}}, ylabel)


def plot_panels(panels: Mapping[str, Mapping[str, Sequence[str | os.PathLike]]],
                out: str | os.PathLike, column: str = "return",
                hlines: Mapping[str, Mapping[str, float]] | None = None,
                ylabel: str | None = None) -> Path:
    """The thesis' kind of figure: one panel per env (``panels[title]``), in it one line (mean
    over seeds) and band (+- std) per method, plus reference lines ``hlines[title]``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(panels)
    fig, axes = plt.subplots(1, n, figsize=(6 * n, 4), squeeze=False)
    for ax, (title, methods) in zip(axes[0], panels.items()):
        for label, paths in methods.items():
            steps, mean, std = curve_stats(paths, column)
            line, = ax.plot(steps, mean, label=f"{label} (n={len(paths)})")
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2, color=line.get_color())
        for label, y in ((hlines or {}).get(title) or {}).items():
            ax.axhline(y, linestyle="--", color="gray", linewidth=1)
            ax.annotate(label, (ax.get_xlim()[0], y), fontsize=8, va="bottom")
        ax.set_xlabel("env steps")
        ax.set_ylabel(ylabel or column)
        ax.set_title(title)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def split_panels(methods: Mapping[str, Sequence]) -> dict[str, dict[str, Sequence]]:
    """``{"env/method": paths}`` -> ``{"env": {"method": paths}}`` (no "/": one untitled panel)."""
    panels: dict[str, dict[str, Sequence]] = {}
    for label, paths in methods.items():
        panel, _, method = label.rpartition("/")
        panels.setdefault(panel, {})[method] = paths
    return panels


def steps_to_reach(path: str | os.PathLike, threshold: float, column: str = "return") -> int | None:
    """The first evaluation step at which ``column`` >= ``threshold`` (None: never)."""
    return next((int(row["step"]) for row in read_eval_csv(path) if row[column] >= threshold), None)


def last_share_mean(rows: Sequence[Mapping], column: str = "return", share: float = 0.2) -> float:
    """The mean of ``column`` over the last ``share`` of a run's evaluations (at least one)."""
    n = max(1, math.ceil(share * len(rows)))
    return float(np.mean([r[column] for r in rows[-n:]]))


def final_table(methods: Mapping[str, Sequence[str | os.PathLike]], column: str = "return",
                reach: float | None = None) -> str:
    """A Markdown table: per method (``env/method`` labels keep the env), seeds, env steps,
    final ``column`` mean +- std across seeds, the mean of each seed's last 20% of evaluations
    (at least one) mean +- std across seeds (a level held, not touched once), and the curve's
    spread across seeds (the std across seeds at each common evaluation step, averaged over
    the steps). With ``reach``: per seed, the first evaluation step at which ``column`` >=
    ``reach`` ("never" if none): beside the two above, not instead of them."""
    head = (f"| method | seeds | env steps | final {column} (mean +- std) | "
            f"last 20% of evaluations (mean +- std) | std across seeds, mean over the curve |")
    rule = "| --- | --- | --- | --- | --- | --- |"
    if reach is not None:
        head, rule = head + f" env steps to {column} >= {reach:g} (per seed) |", rule + " --- |"
    rows = [head, rule]
    for label, paths in methods.items():
        runs = [read_eval_csv(p) for p in paths]
        finals = np.array([r[-1][column] for r in runs])
        lasts = np.array([last_share_mean(r, column) for r in runs])
        steps = sorted({int(r[-1]["step"]) for r in runs})
        _, _, curve_std = curve_stats(paths, column)
        row = (f"| {label} | {len(runs)} | {', '.join(map(str, steps))} | "
               f"{finals.mean():.2f} +- {finals.std():.2f} | "
               f"{lasts.mean():.2f} +- {lasts.std():.2f} | {curve_std.mean():.2f} |")
        if reach is not None:
            hits = [steps_to_reach(p, reach, column) for p in paths]
            row += " " + ", ".join("never" if h is None else str(h) for h in hits) + " |"
        rows.append(row)
    return "\n".join(rows)
