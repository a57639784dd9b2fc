"""A training run's checkpoints: the checksummed state file and the replay buffer beside it,
checked and kept as one.

``checkpoint.pt`` (and the one it replaced, ``checkpoint.pt.prev``; after a divergence,
``checkpoint_last_good.pt``) is written atomically with a checksum (:mod:`airl_torchrl.io`).
The replay buffer it needs goes into its own folder, ``buffer_<env step>/``: only the rows it
holds (a memory-mapped TensorDict, in storage order), and the state file records the folder, a
manifest of its files (size and sha256 each) and the buffer's writer state. Resuming checks
the state file and its buffer against the manifest before anything is loaded, and falls back
to the previous checkpoint, state and buffer together, when either is damaged or missing. A
buffer folder is deleted only once no checkpoint file refers to it.
"""
from __future__ import annotations

import os
import shutil
import warnings
from pathlib import Path

from tensordict import TensorDict
from torchrl.data import ReplayBuffer

from airl_torchrl.io import CorruptFileError, load_checkpoint, sha256_file

LATEST, PREVIOUS, LAST_GOOD = "checkpoint.pt", "checkpoint.pt.prev", "checkpoint_last_good.pt"


def manifest(folder: Path) -> dict[str, list]:
    """``{relative path: [size, sha256]}`` of every file under ``folder``."""
    return {str(p.relative_to(folder)): [p.stat().st_size, sha256_file(p)]
            for p in sorted(folder.rglob("*")) if p.is_file()}


def save_buffer(buffer: ReplayBuffer, run_dir: Path, name: str) -> dict:
    """Write the rows ``buffer`` holds to ``run_dir/name`` (atomically: a temporary folder,
    then a rename) and return what the checkpoint's state records of it."""
    folder, tmp = run_dir / name, run_dir / f".{name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    if len(buffer):
        buffer.storage[: len(buffer)].memmap(tmp / "data")
    files = manifest(tmp)
    shutil.rmtree(folder, ignore_errors=True)
    os.replace(tmp, folder)
    return {"buffer_dir": name, "buffer_manifest": files, "buffer_len": len(buffer),
            "buffer_writer": buffer.writer.state_dict()}


def check_buffer(run_dir: Path, state: dict) -> None:
    """Raise :class:`CorruptFileError` unless the checkpoint's buffer folder holds exactly the
    files of its manifest, of their sizes and checksums."""
    name = state.get("buffer_dir")
    if not name:
        return
    folder = run_dir / name
    expected = state.get("buffer_manifest")
    if expected is None:
        raise CorruptFileError(f"the checkpoint's buffer {folder} has no manifest (written by an "
                               f"older version): it cannot be checked")
    if not folder.is_dir():
        raise CorruptFileError(f"the checkpoint's replay buffer {folder} is missing")
    sizes = {str(p.relative_to(folder)): p.stat().st_size
             for p in folder.rglob("*") if p.is_file()}
    bad = sorted(f for f, (size, _) in expected.items() if sizes.get(f) != size)
    bad += sorted(f for f in sizes if f not in expected)  # a file no checkpoint wrote
    bad += sorted(f for f, (size, digest) in expected.items()
                  if f not in bad and sha256_file(folder / f) != digest)
    if bad:
        raise CorruptFileError(f"the checkpoint's replay buffer {folder} is damaged: {bad} do not "
                               f"match their sizes or checksums")


def load_buffer(buffer: ReplayBuffer, run_dir: Path, state: dict) -> None:
    """Put a checked buffer back: its rows in storage order, then its writer's state (where the
    next write goes, how many were written)."""
    buffer.empty()
    folder = run_dir / state["buffer_dir"] / "data"
    if state["buffer_len"]:
        data = TensorDict.load_memmap(folder)
        if data.shape[0] != state["buffer_len"]:
            raise CorruptFileError(f"the replay buffer {folder} holds {data.shape[0]} rows, its "
                                   f"checkpoint says {state['buffer_len']}")
        buffer.extend(data.to_tensordict())
    buffer.writer.load_state_dict(state["buffer_writer"])


def remove_stale_temporaries(run_dir: Path) -> None:
    """What a write killed half-way leaves: ``.checkpoint*.tmp`` files and ``.buffer_*.tmp``
    folders (full-size copies that no checkpoint refers to)."""
    for p in run_dir.glob(".checkpoint*.tmp"):
        p.unlink(missing_ok=True)
    for p in run_dir.glob(".buffer_*.tmp"):
        shutil.rmtree(p, ignore_errors=True)


class Checkpoints:
    """Which buffer folder each checkpoint file of a run refers to, so that folders are
    deleted only when none does; and the run's checkpoint to resume from."""

    def __init__(self, run_dir: Path):
        self.run_dir = run_dir
        self.buffers: dict[str, str | None] = {}  # checkpoint file name -> its buffer folder

    def saved(self, name: str, buffer_dir: str | None) -> None:
        """Record a checkpoint just written as ``name`` (``checkpoint.pt``: the one it replaced
        is now ``.prev``), then delete the buffer folders no checkpoint refers to."""
        if name == LATEST and LATEST in self.buffers:
            self.buffers[PREVIOUS] = self.buffers[LATEST]
        self.buffers[name] = buffer_dir
        keep = set(self.buffers.values())
        for folder in self.run_dir.glob("buffer_*"):
            if folder.is_dir() and folder.name not in keep:
                shutil.rmtree(folder, ignore_errors=True)

    def latest_good(self) -> tuple[dict, str] | None:
        """The newest checkpoint whose state and buffer both check out, and the name of the file
        it was: ``checkpoint.pt``, else ``.prev`` (which then becomes ``checkpoint.pt``; the
        damaged one is set aside as ``checkpoint.pt.corrupt``, so that the next save does not
        push the good one out). None when the run has no checkpoint; CorruptFileError, naming
        what is wrong with each, when none is usable."""
        remove_stale_temporaries(self.run_dir)
        self._note(LAST_GOOD)
        problems, missing = [], 0
        for name in (LATEST, PREVIOUS):
            path = self.run_dir / name
            if not path.exists():
                problems.append(f"{path} is missing")
                missing += 1
                continue
            try:
                state = load_checkpoint(path)
                check_buffer(self.run_dir, state)
            except CorruptFileError as err:
                problems.append(str(err))
                continue
            if name == PREVIOUS:
                warnings.warn(f"{problems[0]}; resuming from the previous checkpoint {path}")
                latest = self.run_dir / LATEST
                if latest.exists():
                    os.replace(latest, latest.with_name(LATEST + ".corrupt"))
                os.replace(path, latest)  # .prev becomes the latest
            else:
                self._note(PREVIOUS)  # .prev stays a fallback: its buffer is kept
            self.buffers[LATEST] = state.get("buffer_dir")
            return state, name
        if missing == len(problems):  # neither file: the run has no checkpoint yet
            return None
        raise CorruptFileError("no usable checkpoint to resume from: " + "; ".join(problems))

    def _note(self, name: str) -> None:
        """Record the buffer of checkpoint file ``name`` where the run has one (so that it is
        kept); a damaged one is left as it is."""
        path = self.run_dir / name
        if path.exists():
            try:
                self.buffers[name] = load_checkpoint(path).get("buffer_dir")
            except CorruptFileError as err:
                warnings.warn(f"{err}; it is left as it is")


__all__ = ["Checkpoints", "save_buffer", "check_buffer", "load_buffer", "manifest",
           "remove_stale_temporaries", "LATEST", "PREVIOUS", "LAST_GOOD"]
