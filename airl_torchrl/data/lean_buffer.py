"""A TorchRL replay buffer whose one-transition ``add`` and uniform ``sample`` skip TorchRL's
per-call layers (``trainer.buffer=lean``; docs/performance_log.md, seventeenth session).

:class:`LeanReplayBuffer` is a :class:`~torchrl.data.TensorDictReplayBuffer` over a
:class:`~torchrl.data.LazyTensorStorage`. Its ``add`` of one unbatched transition writes the
storage's leaves at the writer's cursor, and its ``sample`` reads them at the sampler's draw.
Both leave the buffer as TorchRL's own ``add`` and ``sample`` do:
- ``add``: the stored values and ``index``; the writer's cursor and write count; the storage's
  length, last cursor and mutation revision; the sampler and the attached entities told; waiters
  notified. The caller's transition is not modified (TorchRL writes into a shallow copy too). A
  transition with other keys than the storage's goes through TorchRL's ``add``;
- ``sample``: the same draw (``torch.randint`` over the storage, with its generator, on its
  device), the buffer's transforms applied (they see the stored ``index`` entry, as TorchRL's
  do), ``index`` set to the draw, the sample counters counted.

Why: right after a gradient update, with the caches cold, TorchRL's ``add`` and ``sample`` each
cost ~0.25 ms more than these on a 2-core CPU (docs/performance_log.md, seventeenth session).

Only the configuration whose behaviour this module writes out takes the lean path (see
:meth:`LeanReplayBuffer.lean_reason`): a batch size; an initialized one-dimensional
``LazyTensorStorage`` of tensors, not shared, not locked, without slot generations, whose nested
TensorDicts have one batch dimension and hold entries; ``TensorDictRoundRobinWriter`` without
generations; ``RandomSampler``; TorchRL's identity collate; a buffer that is not shared; no
prefetch, pinned memory, sample unit or consuming; and a plain ``Compose`` of transforms with no
inverse (no ``in_keys_inv``, the base ``_inv_call``: their ``inv`` returns its input). Anything
else, and the first ``add`` (which initializes the storage), goes through TorchRL.

The plan is made again when the storage, its TensorDict, the writer, the sampler or a transform
is another object than when it was made; after writes through the buffer (``extend``, item
assignment, a fallback ``add``: they may add keys); after loading, emptying or copying. Writes
to the storage itself (``rb.storage.set``) are not seen: write through the buffer. Locking the
storage, or slot generations installed later by another buffer, are checked on every call.
Single-threaded use only: TorchRL's replay and write locks are not taken.
"""
from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn.utils import _set_dispatch_td_nn_modules
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer
from torchrl.data.replay_buffers.storages.utils import _collate_id
from torchrl.data.replay_buffers.writers import TensorDictRoundRobinWriter
from torchrl.envs.transforms import Compose, Transform

INDEX = "index"


class _Standing(str):
    """A refusal that no write can lift (the buffer's parts, or what a write cannot remove).
    After a write through TorchRL every other refusal is checked again."""


def _inverse_is_identity(t: Transform) -> bool:
    """Transform.inv with no inverse keys and the base ``_inv_call``: returns its input."""
    return type(t)._inv_call is Transform._inv_call and not t.in_keys_inv


def _storage_state_refusal(st: LazyTensorStorage) -> str | None:
    """What can change on an initialized storage without replacing it: a lock (TorchRL then
    filters keys), slot generations installed by another buffer's writer."""
    if st._storage_keys is not None or st._storage.is_locked:
        return _Standing("a shared or locked storage")
    if getattr(st, "_slot_generations", None) is not None:
        return _Standing("the storage tracks slot generations")
    return None


class LeanReplayBuffer(TensorDictReplayBuffer):
    """TensorDictReplayBuffer whose ``add`` (one transition) and ``sample`` take the lean path
    where this buffer's configuration allows it (module docstring); TorchRL's otherwise."""

    # TensorDictReplayBuffer's constructor; the plan is made at the first call that can use it
    _lean_key: tuple = ()  # the objects the plan was made for (compared by identity)
    _lean_leaves: dict | None = None  # the storage's tensors (all but index), by key
    _lean_index: torch.Tensor | None = None  # the storage's index entry
    _lean_keyset: frozenset = frozenset()  # the keys a transition must have (index aside)
    _lean_refusal: str | None = None  # why the plan was refused, if it was

    # ---------------------------------------------------------------- plan
    def _config_key(self) -> tuple:
        st = self._storage
        transforms = tuple(self._transform.transforms) if self._transform is not None else ()
        return (st, getattr(st, "_storage", None), self._writer, self._sampler, self._transform,
                *transforms)

    def lean_reason(self) -> str | None:
        """Why the lean path is not taken, or None when it is, checked now from scratch (the
        calls follow the plan, made again as the module docstring says)."""
        if getattr(self, "_delayed_init", False) and not self.initialized:
            return "the buffer is not initialized yet (delayed_init)"
        st, w = self._storage, self._writer
        if type(self) is not LeanReplayBuffer:
            return _Standing(f"a subclass ({type(self).__name__})")
        if self._batch_size is None:
            return _Standing("no batch size")
        if getattr(self, "shared", False):
            return _Standing("a shared buffer")
        if type(st) is not LazyTensorStorage:
            return _Standing(f"storage {type(st).__name__}, not LazyTensorStorage")
        if not st.initialized:
            return "the storage is not initialized yet"
        td = st._storage
        if st.ndim != 1 or type(td) is not TensorDict:
            return _Standing("not a one-dimensional TensorDict storage")
        if (reason := _storage_state_refusal(st)) is not None:
            return reason
        if any(True for _ in td.non_tensor_items(True)) or not all(
                type(v) is torch.Tensor for v in td.values(True, True)):
            return _Standing("entries that are not tensors")
        nested = [v for v in td.values(True) if isinstance(v, TensorDictBase)]
        if any(type(v) is not TensorDict or v.batch_dims != 1 for v in nested):
            return "a nested TensorDict of another type or with more batch dimensions"
        if any(v.is_empty() for v in nested):
            return "an empty nested TensorDict"
        if type(w) is not TensorDictRoundRobinWriter or w._track_generations:
            return _Standing(f"writer {type(w).__name__} "
                             f"(generations tracked: {w._track_generations})")
        if type(self._sampler) is not RandomSampler:
            return _Standing(f"sampler {type(self._sampler).__name__}, not RandomSampler")
        if self._collate_fn is not _collate_id or self._pin_memory or self._prefetch:
            return _Standing("a collate function, pinned memory or prefetching")
        if self._sample_unit is not None or self._is_consuming():
            return _Standing("a sample unit or a consuming sampler")
        if self._transform is not None and (type(self._transform) is not Compose or not all(
                map(_inverse_is_identity, self._transform.transforms))):
            return _Standing("a transform with an inverse")
        if INDEX not in td.keys():
            return "no index entry in the storage"
        return None

    def _lean(self) -> bool:
        if getattr(self, "_delayed_init", False) and not self.initialized:
            return False  # TorchRL's methods initialize the buffer
        key = self._config_key()
        if len(key) != len(self._lean_key) or any(a is not b for a, b in zip(key, self._lean_key)):
            self._forget_plan()
            self._lean_key = key
            self._lean_refusal = self.lean_reason()
            if self._lean_refusal is None:
                td = self._storage._storage
                self._lean_leaves = {k: td.get(k) for k in td.keys(True, True) if k != INDEX}
                self._lean_index = td.get(INDEX)
                self._lean_keyset = frozenset(self._lean_leaves)
        if self._lean_leaves is None:
            return False
        return _storage_state_refusal(self._storage) is None  # it can change on the same objects

    def _forget_plan(self) -> None:
        self._lean_key = ()
        self._lean_leaves = self._lean_index = self._lean_refusal = None
        self._lean_keyset = frozenset()

    def _through_torchrl(self, write, *args, replan: bool = True, **kwargs):
        """A write by TorchRL's ``write``: it may initialize the storage or add keys, so plan
        again after it, unless ``replan`` is False or the refusal is one no write can lift
        (e.g. a transform with an inverse)."""
        refusal = self._lean_refusal
        replan = replan and not isinstance(refusal, _Standing)
        try:
            return write(*args, **kwargs)
        finally:
            if replan:
                self._forget_plan()

    def __getstate__(self):
        state = super().__getstate__()
        for k in [k for k in state if k.startswith("_lean_")]:  # a copy plans on its own tensors
            del state[k]
        return state

    def loads(self, *args, **kwargs):
        return self._through_torchrl(super().loads, *args, **kwargs)

    def load_state_dict(self, *args, **kwargs):
        return self._through_torchrl(super().load_state_dict, *args, **kwargs)

    def empty(self, *args, **kwargs):
        return self._through_torchrl(super().empty, *args, **kwargs)

    def extend(self, *args, **kwargs):
        return self._through_torchrl(super().extend, *args, **kwargs)

    def __setitem__(self, index, value) -> None:
        return self._through_torchrl(super().__setitem__, index, value)

    # ---------------------------------------------------------------- add
    def add(self, data: TensorDictBase) -> int:
        if data.batch_dims or self._service_shutdown or not self._lean():
            return self._through_torchrl(super().add, data)
        keys = set(data.keys(True, True))
        keys.discard(INDEX)  # TorchRL overwrites a transition's own index
        if keys != self._lean_keyset:  # TorchRL's add fills what it has; new keys: plan again
            return self._through_torchrl(super().add, data, replan=bool(keys - self._lean_keyset))
        st, w = self._storage, self._writer
        # TensorDictRoundRobinWriter.add: the cursor first, then the write
        i = w._cursor
        w._cursor = (i + 1) % st.max_size
        w._write_count += 1
        # TensorStorage.set(i, data)
        st._set_last_cursor(i)
        st._len = min(st._len + 1, st.max_size)
        for k, leaf in self._lean_leaves.items():
            leaf[i] = data.get(k)
        self._lean_index[i] = i
        st._bump_mutation_revision()
        w._mark_update_entities(i)
        self._sampler.add(i)
        self._notify_replay_state_change()
        return i

    # ---------------------------------------------------------------- read and sample
    def _rows(self, index: torch.Tensor, length: int) -> TensorDict:
        """The storage's tensors (index aside) at ``index`` of its first ``length`` rows."""
        leaves = self._lean_leaves.items()
        if length < self._storage.max_size:  # what TorchRL's storage indexes: the rows written
            leaves = [(k, leaf[:length]) for k, leaf in leaves]
        rows = {k: leaf[index] for k, leaf in leaves}
        return TensorDict(rows, index.shape, device=self._storage._storage.device)

    def read(self, index: torch.Tensor) -> TensorDict:
        """The storage's rows at ``index``, every entry (``index`` included), no transform:
        ``self.storage[index]`` (which indexes the rows written so far), by leaf where the lean
        path is taken and ``index`` is a tensor of integers."""
        if (not isinstance(index, torch.Tensor) or index.dtype not in (torch.int64, torch.int32)
                or not self._lean()):
            return self.storage[index]
        n = len(self._storage)
        td = self._rows(index, n)
        td.set(INDEX, self._lean_index[:n][index] if n < self._storage.max_size
               else self._lean_index[index])
        return td

    def sample(self, batch_size: int | None = None, return_info: bool = False, *args, **kwargs) -> Any:
        if (args or kwargs or return_info or self._service_shutdown or not self._lean()
                or self._sample_dependency is not None or len(self._storage) == 0
                or batch_size not in (None, self._batch_size)):
            return super().sample(batch_size, return_info, *args, **kwargs)  # and its errors
        batch_size = self._batch_size
        st = self._storage
        # RandomSampler.sample: storage._rand_given_ndim
        index = torch.randint(0, len(st), (batch_size,), generator=st._rng,
                              device=getattr(st, "device", None))
        data = self._rows(index, st.max_size)  # a draw below len: no slice needed
        if self._transform is not None and len(self._transform):
            data.set(INDEX, self._lean_index[index])  # what TorchRL's transforms see
            with _set_dispatch_td_nn_modules(True):
                data = self._transform(data)
        data.set(INDEX, index)  # TorchRL sets the draw after the transforms
        self._increment_counter("_sample_call_count_value", 1)
        self._increment_counter("_sampled_item_count_value", batch_size)
        return data


BUFFERS = ("torchrl", "lean")


def make_replay_buffer(size: int, batch_size: int, device: str | torch.device = "cpu",
                       kind: str = "torchrl", transform: Transform | None = None
                       ) -> TensorDictReplayBuffer:
    """A uniform buffer over a LazyTensorStorage: TorchRL's (``kind="torchrl"``) or its lean
    subclass (``"lean"``: the same storage, state and draws, fewer per-call layers)."""
    if kind not in BUFFERS:
        raise ValueError(f"buffer must be one of {BUFFERS}, got {kind!r}")
    cls = LeanReplayBuffer if kind == "lean" else TensorDictReplayBuffer
    return cls(storage=LazyTensorStorage(size, device=device), batch_size=batch_size,
               transform=transform)


__all__ = ["BUFFERS", "LeanReplayBuffer", "make_replay_buffer"]
