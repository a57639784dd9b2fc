"""Safe files: atomic writes, checksummed checkpoints, clear errors on missing or corrupt files."""
from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import torch


class CorruptFileError(RuntimeError):
    """A checkpoint, artifact or dataset that is missing, truncated or corrupt."""


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def atomic_write_bytes(path: str | os.PathLike, data: bytes, keep_previous: bool = False) -> None:
    """Write to a temporary file in the same folder, fsync, then rename over ``path``. With
    ``keep_previous`` an existing ``path`` is first renamed to ``<name>.prev``, once the new
    file is fully on disk: a failed write leaves both as they were."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if keep_previous and path.exists():
            os.replace(path, path.with_name(path.name + ".prev"))
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_bytes(path, json.dumps(obj, indent=2, sort_keys=True, default=str).encode())


# A checkpoint file is: 8-byte magic, 64 hex chars of sha256 of the payload, the torch payload.
_MAGIC = b"AIRLCKP1"


def save_checkpoint(path: str | os.PathLike, state: dict, keep_previous: bool = True) -> None:
    """Atomically save ``state`` with a checksum. With ``keep_previous`` the file being replaced
    is kept as ``<name>.prev`` (until the next save), so a crash at any point leaves a loadable
    checkpoint (:class:`airl_torchrl.checkpoints.Checkpoints` falls back to it)."""
    buf = io.BytesIO()
    torch.save(state, buf)
    payload = buf.getvalue()
    atomic_write_bytes(path, _MAGIC + sha256_bytes(payload).encode() + payload, keep_previous)


def require_file(path: str | os.PathLike, option: str) -> None:
    """A clear error naming the config or command-line ``option`` that gave a missing file
    (before anything runs; :func:`load_checkpoint` would name only the path)."""
    if not Path(path).is_file():
        raise ValueError(f"{option}: no such file {path}")


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict:
    """Load a checkpoint written by :func:`save_checkpoint`, verifying its checksum."""
    path = Path(path)
    if not path.is_file():
        raise CorruptFileError(f"checkpoint {path} does not exist")
    data = path.read_bytes()
    if len(data) < len(_MAGIC) + 64 or not data.startswith(_MAGIC):
        raise CorruptFileError(f"checkpoint {path} is truncated or not an airl_torchrl checkpoint "
                               f"({len(data)} bytes)")
    digest, payload = data[len(_MAGIC):len(_MAGIC) + 64].decode(errors="replace"), data[len(_MAGIC) + 64:]
    if sha256_bytes(payload) != digest:
        raise CorruptFileError(f"checkpoint {path} is truncated or corrupt (checksum mismatch)")
    return torch.load(io.BytesIO(payload), map_location=map_location, weights_only=False)
