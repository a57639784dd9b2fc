"""Per-run logging: the run folder's files (a JSON-lines file of every logged metric, and an
evaluation CSV: what the plotting command reads), and any TorchRL loggers
(``torchrl.record.loggers``: ``WandbLogger``, ``CSVLogger``, ...) the same scalars go to.

The recipes add a ``WandbLogger`` (``logger.wandb``), offline unless ``WANDB_MODE`` says
otherwise; its run id is kept in the run folder (``wandb_id``), so a resumed run continues the
same wandb run.
"""
from __future__ import annotations

import csv
import io
import json
import os
import warnings
from pathlib import Path
from typing import Any, Mapping, Sequence

from airl_torchrl.io import atomic_write_bytes, atomic_write_json


def wandb_mode() -> str:
    """``WANDB_MODE`` when set; else offline (never reach a server by default), except under a
    W&B sweep agent (it sets ``WANDB_SWEEP_ID``), whose runs report to the sweep's server."""
    return os.environ.get("WANDB_MODE") or ("online" if os.environ.get("WANDB_SWEEP_ID") else "offline")


class RunLogger:
    """``config.json``, ``metrics.jsonl`` and ``eval.csv`` in ``run_dir``, and every metric also
    to each of ``loggers`` (TorchRL ``Logger``s; eval metrics as ``eval/<name>``)."""

    def __init__(self, run_dir: str | os.PathLike, config: Mapping[str, Any] | None = None,
                 loggers: Sequence = ()):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.metrics_path = self.run_dir / "metrics.jsonl"
        self.eval_path = self.run_dir / "eval.csv"
        self._eval_fields: list[str] | None = None
        self.loggers = list(loggers)
        self.config = config
        if not (self.run_dir / "config.json").exists():
            self.write_config()

    def write_config(self) -> None:
        """Write ``config.json`` (the trainer rewrites it once a resumed run's settings are
        accepted: an existing one stays as it is until then)."""
        if self.config is not None:
            atomic_write_json(self.run_dir / "config.json", self.config)

    def log(self, metrics: Mapping[str, float], step: int) -> None:
        row = {"step": int(step), **{k: float(v) for k, v in metrics.items()}}
        with open(self.metrics_path, "a") as f:
            f.write(json.dumps(row) + "\n")
        for logger in self.loggers:
            logger.log_metrics(dict(metrics), step=int(step))

    def log_eval(self, metrics: Mapping[str, float], step: int) -> None:
        row = {"step": int(step), **{k: float(v) for k, v in metrics.items()}}
        new = not self.eval_path.exists() or self.eval_path.stat().st_size == 0
        if self._eval_fields is None:
            self._eval_fields = list(row) if new else next(csv.reader(open(self.eval_path)))
        added = [k for k in row if k not in self._eval_fields]
        if added and not new:  # a column appears (e.g. eval_critic switched on at resume)
            with open(self.eval_path, newline="") as f:
                old_rows = list(csv.DictReader(f))
            self._eval_fields += added
            text = io.StringIO()
            writer = csv.DictWriter(text, fieldnames=self._eval_fields, lineterminator="\n")
            writer.writeheader()
            writer.writerows(old_rows)  # earlier rows leave the new columns empty
            atomic_write_bytes(self.eval_path, text.getvalue().encode())
        elif added:
            self._eval_fields += added
        with open(self.eval_path, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self._eval_fields, extrasaction="ignore",
                                    lineterminator="\n")
            if new:
                writer.writeheader()
            writer.writerow(row)
        self.log({f"eval/{k}": v for k, v in metrics.items()}, step)

    def truncate_after(self, step: int) -> None:
        """Drop logged rows after ``step`` (a resumed run continues from a checkpoint), and a
        row a crash cut short (a last line without its line end, or one that does not parse),
        with a warning naming the file."""
        def complete_lines(path: Path) -> list[str]:
            text = path.read_text()
            lines = text.splitlines()
            if lines and not text.endswith("\n"):
                warnings.warn(f"{path}: its last line was cut short (a killed write); dropped")
                lines = lines[:-1]
            return lines

        if self.metrics_path.exists():
            kept = []
            for n, line in enumerate(complete_lines(self.metrics_path), 1):
                try:
                    if line and json.loads(line)["step"] <= step:
                        kept.append(line)
                except (json.JSONDecodeError, KeyError, TypeError):
                    warnings.warn(f"{self.metrics_path}: line {n} is not a record; dropped")
            atomic_write_bytes(self.metrics_path, "".join(r + "\n" for r in kept).encode())
        if self.eval_path.exists():
            lines = complete_lines(self.eval_path)
            header, kept = lines[:1], []
            for n, line in enumerate(lines[1:], 2):
                fields = line.split(",")
                try:
                    values = [float(f) for f in fields if f != ""]
                except ValueError:
                    values = None
                if values is None or len(fields) != len(header[0].split(",")):
                    warnings.warn(f"{self.eval_path}: row {n} is not a complete row; dropped")
                elif values[0] <= step:
                    kept.append(line)
            atomic_write_bytes(self.eval_path, "".join(ln + "\n" for ln in header + kept).encode())
            self._eval_fields = None

    def close(self) -> None:
        for logger in self.loggers:
            logger.close()
        self.loggers = []


def wandb_logger(run_dir: str | os.PathLike, name: str, project: str, group: str | None,
                 config: Mapping[str, Any]):
    """TorchRL's ``WandbLogger`` for a run folder: offline unless ``WANDB_MODE`` (or a sweep
    agent) says otherwise; its run id is made once and kept in ``run_dir/wandb_id``, so a
    resumed run (the same folder) continues the same wandb run."""
    from torchrl.record.loggers import WandbLogger

    os.environ.setdefault("WANDB_SILENT", "true")
    mode = wandb_mode()
    id_path = Path(run_dir) / "wandb_id"
    if id_path.is_file():
        run_id = id_path.read_text().strip()
    else:
        import secrets

        run_id = secrets.token_hex(4)  # wandb ids: lowercase letters and digits
        id_path.write_text(run_id)
    return WandbLogger(exp_name=name, offline=mode != "online", save_dir=str(run_dir),
                       id=run_id, project=project, group=group, config=dict(config),
                       mode=mode, log_env_packages=False)


def read_eval_csv(path: str | os.PathLike) -> list[dict[str, float]]:
    """The rows of an ``eval.csv``; a ValueError naming the file when a row is cut short or
    the steps do not increase (two runs written into one file)."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        try:
            rows = [{k: float(v) if v != "" else float("nan") for k, v in row.items()}
                    for row in reader]
        except (TypeError, ValueError):
            raise ValueError(f"{path}: row {reader.line_num} is not a complete row") from None
    steps = [row["step"] for row in rows]
    if any(b <= a for a, b in zip(steps, steps[1:])):
        raise ValueError(f"{path}: its steps do not increase ({', '.join(f'{s:g}' for s in steps)}):"
                         f" more than one run was logged into it")
    return rows
