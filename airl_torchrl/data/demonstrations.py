"""Demonstration datasets in TorchRL's TED layout, stored as a memory-mapped TensorDict.

A dataset folder holds ``data/`` (the memmapped TensorDict: ``observation``, ``action``,
``("next", "observation" | "reward" | "done" | "terminated" | "truncated")``, ``episode``,
``step``) and ``metadata.json`` (env id, shapes, number of trajectories, expert returns, seeds,
the command that made it, package versions, subsampling, sha256 of every file under
``data/``). Loading checks
the checksums, the shapes against an env, and that the data is finite.
"""
from __future__ import annotations

import json
import os
import platform
import shutil
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import TensorDictReplayBuffer
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from airl_torchrl.data.replay import make_replay_buffer
from airl_torchrl.envs import env_shapes
from airl_torchrl.transforms.absorbing import has_absorbing_state
from airl_torchrl.io import CorruptFileError, atomic_write_json, sha256_bytes, sha256_file

TED_KEYS = ("observation", "action", ("next", "observation"), ("next", "reward"),
            ("next", "done"), ("next", "terminated"), ("next", "truncated"))
FORMAT_VERSION = 2  # 2: metadata.json's own fields are checksummed too ("metadata_sha256")


class DemonstrationError(ValueError):
    """Demonstrations that do not fit the env or the learner, or are not usable."""


def package_versions() -> dict[str, str]:
    import gymnasium
    import mujoco
    import tensordict
    import torchrl

    import airl_torchrl

    return {"python": platform.python_version(), "torch": torch.__version__,
            "torchrl": torchrl.__version__, "tensordict": tensordict.__version__,
            "gymnasium": gymnasium.__version__, "mujoco": mujoco.__version__,
            "airl_torchrl": airl_torchrl.__version__}


@dataclass
class Demonstrations:
    data: TensorDictBase
    metadata: dict = field(default_factory=dict)

    @property
    def num_transitions(self) -> int:
        return int(self.data.shape[0])

    def replay_buffer(self, batch_size: int, transform=None,
                      device: str | torch.device = "cpu",
                      keys: Sequence | None = None) -> TensorDictReplayBuffer:
        """The demonstrations as a TorchRL replay buffer (loaded into memory); ``keys``: only
        these entries (those present; ValueError if none is), e.g. what a discriminator reads,
        so that a sampled batch gathers fewer leaves."""
        if batch_size <= 0:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        data = self.data
        if keys is not None:
            data = data.select(*keys, strict=False)
            if data.is_empty():
                raise ValueError(f"none of the keys {list(keys)} is in the demonstrations")
        data = data.to_tensordict()  # an in-memory copy
        rb = make_replay_buffer(self.num_transitions, batch_size, device, transform)
        rb.extend(data)
        return rb

    def check_env(self, env: EnvBase) -> None:
        """Raise :class:`DemonstrationError` unless observation and action shapes match ``env``."""
        shapes = env_shapes(env)
        for name in ("observation", "action"):
            mine = tuple(self.data[name].shape[1:])
            if mine != shapes[name]:
                hint = ""
                if name == "observation" and mine[:-1] == shapes[name][:-1]:
                    if mine[-1] + 1 == shapes[name][-1] and has_absorbing_state(env):
                        hint = ("; the learner uses absorbing states but the demonstrations are not "
                                "wrapped (airl_torchrl.transforms.wrap_absorbing_demonstrations)")
                    elif mine[-1] == shapes[name][-1] + 1 and self.metadata.get("absorbing"):
                        hint = ("; the demonstrations are wrapped with absorbing states but the "
                                "learner's env has no AbsorbingState transform")
                raise DemonstrationError(
                    f"demonstration {name} shape {mine} does not match the env's {shapes[name]} "
                    f"(demonstrations of {self.metadata.get('env_id', '?')!r}){hint}")


def validate_ted(data: TensorDictBase, source: str = "demonstrations") -> None:
    """Check the TED keys are present, 1-D batch, of the layout's dtypes and shapes (float32
    observations, actions and rewards; bool flags; rewards and flags [N, 1]; s' shaped as s),
    and every float entry is finite."""
    missing = [k for k in TED_KEYS if k not in data.keys(include_nested=True)]
    if missing:
        raise DemonstrationError(f"{source} lacks TED keys {missing}")
    if data.batch_dims != 1 or data.shape[0] == 0:
        raise DemonstrationError(f"{source} must be a non-empty flat batch of transitions, "
                                 f"got batch shape {tuple(data.shape)}")
    n = data.shape[0]
    for key in TED_KEYS:
        v, flag = data.get(key), key[-1] in ("done", "terminated", "truncated")
        want = torch.bool if flag else torch.float32
        if v.dtype != want:
            raise DemonstrationError(f"{source}: {key!r} must be {want}, got {v.dtype} (cast it, "
                                     f"e.g. .{'bool' if flag else 'float'}())")
        if (flag or key == ("next", "reward")) and tuple(v.shape) != (n, 1):
            raise DemonstrationError(f"{source}: {key!r} must have shape [{n}, 1] (TorchRL's "
                                     f"trailing 1), got {list(v.shape)} (.reshape({n}, 1))")
    if data.get(("next", "observation")).shape != data.get("observation").shape:
        raise DemonstrationError(f"{source}: ('next', 'observation') has shape "
                                 f"{list(data.get(('next', 'observation')).shape)}, the "
                                 f"observation {list(data.get('observation').shape)}")
    for key in data.keys(include_nested=True, leaves_only=True):
        v = data.get(key)
        if v.is_floating_point() and not torch.isfinite(v).all():
            n = int((~torch.isfinite(v)).sum())
            raise DemonstrationError(f"{source} has {n} non-finite (NaN/inf) values in {key!r}")


def metadata_checksum(meta: dict) -> str:
    """sha256 of the metadata's fields (all but the checksums), as canonical JSON: editing one
    (``subsample`` weighs DAC's demonstrations, ``env_id`` is checked against the env) is seen."""
    fields = {k: v for k, v in meta.items() if k not in ("checksums", "metadata_sha256")}
    return sha256_bytes(json.dumps(fields, sort_keys=True, default=str).encode())


def _file_checksums(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): sha256_file(p)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def save_demonstrations(path: str | os.PathLike, data: TensorDictBase, metadata: dict,
                        overwrite: bool = False) -> Path:
    """Write ``data`` (TED layout) and ``metadata`` to ``path``; atomic at the folder level."""
    validate_ted(data)
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; pass overwrite=True to replace it "
                              "(--overwrite on the airl-torchrl CLI, overwrite=true in recipes)")
    tmp = path.with_name(f".{path.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    data.detach().cpu().memmap(tmp / "data")
    computed = {"format_version": FORMAT_VERSION, "num_transitions": int(data.shape[0]),
                "observation_shape": list(data["observation"].shape[1:]),
                "action_shape": list(data["action"].shape[1:]), "versions": package_versions()}
    meta = {**{k: v for k, v in metadata.items() if k != "checksums"}, **computed}
    meta["checksums"] = _file_checksums(tmp / "data")
    meta["metadata_sha256"] = metadata_checksum(json.loads(json.dumps(meta, default=str)))
    atomic_write_json(tmp / "metadata.json", meta)
    old = path.with_name(f".{path.name}.old")
    if path.exists():  # keep the old dataset until the new one is in place
        shutil.rmtree(old, ignore_errors=True)
        os.replace(path, old)
    os.replace(tmp, path)
    shutil.rmtree(old, ignore_errors=True)
    return path


def load_demonstrations(path: str | os.PathLike, env: EnvBase | None = None,
                        verify: bool = True) -> Demonstrations:
    """Load a dataset saved by :func:`save_demonstrations`; checks integrity and, given ``env``,
    shapes. Raises :class:`~airl_torchrl.io.CorruptFileError` or :class:`DemonstrationError`."""
    path = Path(path)
    meta_path = path / "metadata.json"
    if not path.is_dir():
        raise CorruptFileError(f"demonstration dataset {path} does not exist")
    if not meta_path.is_file():
        raise CorruptFileError(f"demonstration dataset {path} has no metadata.json")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as err:
        raise CorruptFileError(f"{meta_path} is truncated or corrupt: {err}") from None
    if verify:
        expected = meta.get("checksums", {})
        actual = _file_checksums(path / "data") if (path / "data").is_dir() else {}
        bad = sorted(k for k in expected if actual.get(k) != expected[k])
        if bad or not expected:
            raise CorruptFileError(f"demonstration dataset {path} is truncated or corrupt: "
                                   f"files {bad or ['data/']} do not match their checksums")
        if "metadata_sha256" not in meta:
            warnings.warn(f"{meta_path} has no checksum of its own fields (written by an older "
                          f"version): edits to it cannot be detected; save the dataset again "
                          f"(save_demonstrations) to add one")
        elif metadata_checksum(meta) != meta["metadata_sha256"]:
            raise CorruptFileError(f"{meta_path} was edited or is corrupt: its fields do not "
                                   f"match their checksum (metadata_sha256)")
    try:
        data = TensorDict.load_memmap(path / "data")
    except Exception as err:  # noqa: BLE001 - any failure here means an unreadable dataset
        raise CorruptFileError(f"cannot read demonstration dataset {path}: {err}") from None
    if data.shape[0] != meta.get("num_transitions"):
        raise CorruptFileError(f"demonstration dataset {path} holds {data.shape[0]} transitions, "
                               f"metadata says {meta.get('num_transitions')}")
    validate_ted(data, source=f"demonstration dataset {path}")
    demos = Demonstrations(data, meta)
    if env is not None:
        demos.check_env(env)
    return demos


def from_ted(data: TensorDictBase, env_id: str, **metadata) -> Demonstrations:
    """Wrap a user's own TED data (e.g. converted from Minari) as :class:`Demonstrations`."""
    if data.batch_dims > 1:
        data = data.reshape(-1)
    validate_ted(data, source="TED data")
    return Demonstrations(data, {"env_id": env_id, **metadata})


@torch.no_grad()
def collect_demonstrations(env: EnvBase, policies: Sequence[Callable], n_trajectories: int,
                           subsample: int = 1, deterministic: bool = True,
                           max_steps: int = 100_000, generator: torch.Generator | None = None,
                           ) -> tuple[TensorDict, list[float]]:
    """Roll out ``n_trajectories`` whole episodes, cycling through ``policies``; keep every
    ``subsample``-th transition from a random offset, and always the terminal one (DAC).
    Returns the TED data and the true return of every (full) trajectory."""
    from airl_torchrl.evaluation import require_one_env

    if n_trajectories < 1 or subsample < 1:
        raise ValueError("n_trajectories and subsample must be >= 1")
    require_one_env(env, "collect_demonstrations")
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    keep = ["observation", "action"] + [("next", k[1]) for k in TED_KEYS if k[0] == "next"]
    chunks, returns = [], []
    with set_exploration_type(mode):
        for i in range(n_trajectories):
            traj = env.rollout(max_steps, policies[i % len(policies)], break_when_any_done=True)
            returns.append(float(traj["next", "reward"].sum()))
            traj = traj.select(*keep)
            T = traj.shape[0]
            traj.set("episode", torch.full((T,), i, dtype=torch.int64))
            traj.set("step", torch.arange(T))
            chunks.append(subsample_trajectory(traj, subsample, generator))
    return torch.cat(chunks, 0), returns


def subsample_trajectory(traj: TensorDictBase, k: int,
                         generator: torch.Generator | None = None) -> TensorDictBase:
    """DAC's subsampling of one trajectory (in time order): every ``k``-th transition from a
    random offset in {0, ..., k-1}, and always the terminal one (DAC never drops the transition
    into the absorbing state; it is weighted by 1/k instead, see
    ``wrap_absorbing_demonstrations``)."""
    if k == 1:
        return traj
    T = traj.shape[0]
    offset = int(torch.randint(k, (1,), generator=generator))
    keep_idx = torch.arange(offset, max(offset, T), k)
    if bool(traj["next", "terminated"][-1]) and (len(keep_idx) == 0 or keep_idx[-1] != T - 1):
        keep_idx = torch.cat([keep_idx, torch.tensor([T - 1])])
    return traj[keep_idx]


def subsampled_view(data: TensorDictBase, k: int, seed: int = 0) -> TensorDictBase:
    """Whole-trajectory demonstrations (an ``episode`` entry) subsampled as DAC's are (each
    trajectory by :func:`subsample_trajectory`, offsets drawn from ``seed``), e.g. the first 4
    trajectories of a 50-trajectory set every 20 steps."""
    if k < 1:
        raise ValueError(f"subsample must be >= 1, got {k}")
    if k == 1:
        return data
    generator = torch.Generator().manual_seed(seed)
    episodes = data["episode"]
    return torch.cat([subsample_trajectory(data[episodes == e], k, generator)
                      for e in torch.unique(episodes, sorted=True)], 0)
