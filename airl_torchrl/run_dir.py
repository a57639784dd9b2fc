"""Run folders: made, locked, continued and replaced safely.

A run folder holds a manifest, ``.airl_torchrl_run.json``, of the entries the project wrote
into it (``seed_<k>/``, ``summary.json``, ``demos/``, ...): ``overwrite=true`` deletes those and
nothing else, and ``resume=true`` needs it (a mistyped ``run_dir`` is refused rather than
started from scratch). ``.lock`` is locked (``flock``) by the process writing the folder, for as
long as that process lives: a second process is refused, and a lock left by a killed one is
free.
"""
from __future__ import annotations

import fcntl
import json
import os
import shutil
from pathlib import Path

MANIFEST = ".airl_torchrl_run.json"
_HELD: dict[str, int] = {}  # run folder -> the descriptor this process holds its lock through


def lock_run_dir(run_dir: Path) -> None:
    """Take ``run_dir/.lock`` for this process (until it exits); RuntimeError naming the
    process that holds it otherwise."""
    key = str(Path(run_dir).resolve())
    if key in _HELD:
        return
    path = Path(run_dir) / ".lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.read(fd, 32).decode(errors="replace").strip() or "?"
        os.close(fd)
        raise RuntimeError(f"run directory {run_dir} is in use by process {holder}") from None
    os.ftruncate(fd, 0)
    os.write(fd, str(os.getpid()).encode())
    _HELD[key] = fd


def _manifest(run_dir: Path) -> dict | None:
    path = run_dir / MANIFEST
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is corrupt ({err}); the folder's own files are unknown: "
                         f"choose another run_dir") from None


def _write_manifest(run_dir: Path, entries: list[str]) -> None:
    from airl_torchrl.io import atomic_write_json

    atomic_write_json(run_dir / MANIFEST, {"written_by": "airl_torchrl", "entries": entries})


def own(path: str | os.PathLike) -> Path:
    """Record ``path`` (or the entry of its run folder it lies in) in the manifest of the run
    folder it is in, as something the project wrote; returns ``path``."""
    path = Path(path)
    for folder in path.parents:
        manifest = _manifest(folder)
        if manifest is not None:
            entry = path.relative_to(folder).parts[0]
            if entry not in manifest["entries"]:
                _write_manifest(folder, [*manifest["entries"], entry])
            break
    return path


def prepare_run_dir(run_dir: str | Path, overwrite: bool, resume: bool = False) -> Path:
    """The run folder, locked by this process: a new one (with an empty manifest); with
    ``resume`` the existing run; with ``overwrite`` an existing run's own entries deleted
    first. Refused: an existing run without ``overwrite`` or ``resume``; ``resume`` where there
    is no run; a folder holding a run this version did not record (no manifest)."""
    run_dir = Path(run_dir)
    manifest = _manifest(run_dir)
    looks_like_a_run = run_dir.is_dir() and ((run_dir / "summary.json").exists()
                                             or any(run_dir.glob("seed_*")))
    if resume:
        if manifest is None and looks_like_a_run:
            raise ValueError(f"resume=true, but {run_dir} holds a run of an older version (no "
                             f"{MANIFEST}): its checkpoints cannot be checked, so it cannot be "
                             f"resumed; start a new run (another run_dir)")
        if manifest is None:
            raise ValueError(f"resume=true, but {run_dir} holds no run to resume (a mistyped "
                             f"run_dir?); leave resume=true out to start a run there")
        lock_run_dir(run_dir)
        for stale in run_dir.glob(f"{MANIFEST}.*.tmp"):  # a manifest write a kill cut short
            stale.unlink(missing_ok=True)
        return run_dir
    if manifest is not None:
        if not overwrite:
            raise FileExistsError(f"run directory {run_dir} already holds a run ({MANIFEST}); "
                                  "pass overwrite=true to replace it (or choose another run_dir)")
        lock_run_dir(run_dir)  # not while another process writes it
        for entry in manifest["entries"]:
            target = run_dir / entry
            shutil.rmtree(target) if target.is_dir() else target.unlink(missing_ok=True)
    elif looks_like_a_run:
        raise FileExistsError(f"run directory {run_dir} holds a run that no manifest records (of "
                              "an older version, or not ours): move it away or choose another "
                              "run_dir; nothing was deleted")
    run_dir.mkdir(parents=True, exist_ok=True)
    lock_run_dir(run_dir)
    _write_manifest(run_dir, [])
    return run_dir


__all__ = ["prepare_run_dir", "lock_run_dir", "own", "MANIFEST"]
