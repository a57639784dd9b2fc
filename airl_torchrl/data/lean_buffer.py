"""A TorchRL replay buffer whose one-transition ``add`` and uniform ``sample`` skip TorchRL's
per-call layers (``trainer.buffer=lean``; docs/performance.md, seventeenth session).

:class:`LeanReplayBuffer` is a :class:`~torchrl.data.TensorDictReplayBuffer` over a
:class:`~torchrl.data.LazyTensorStorage`. Its ``add`` of one unbatched transition writes the
storage's leaves at the writer's cursor, and its ``sample`` reads them at the sampler's draw.
Both leave the buffer as TorchRL's own ``add`` and ``sample`` do:
- ``add``: the stored values and ``index``; the writer's cursor and write count; the storage's
  length, last cursor and mutation revision; the sampler and the attached entities told; waiters
  notified. The caller's transition is not modified (TorchRL writes into a shallow copy too);
- ``sample``: the same draw (``torch.randint`` over the storage, with its generator, on its
  device), the buffer's transforms applied, ``index`` set, the sample counters counted.

Why: right after a gradient update, with the caches cold, TorchRL's ``add`` took ~0.5 ms and its
``sample`` ~0.7 ms on a 2-core CPU; the leaves alone take ~0.1 ms and ~0.4 ms.

Only the configuration whose behaviour this module writes out takes the lean path: exactly a
``TensorDictReplayBuffer`` with an initialized one-dimensional ``LazyTensorStorage`` (not
shared, not locked), ``TensorDictRoundRobinWriter`` without generations, ``RandomSampler``,
TorchRL's identity collate, no prefetch, no pinned memory, no sample unit, no consuming, and
transforms whose inverse is the identity. Anything else (and the first ``add``, which initializes
the storage) goes through TorchRL. The check is cheap and runs on every call, so a transform
appended later, or a swapped sampler, is honoured. ``extend``, checkpoints (``dumps``/``loads``,
``state_dict``) and every other method are TorchRL's. Single-threaded use only: TorchRL's
replay and write locks are not taken.
"""
from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn.utils import _set_dispatch_td_nn_modules
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer
from torchrl.data.replay_buffers.storages.utils import _collate_id
from torchrl.data.replay_buffers.writers import TensorDictRoundRobinWriter
from torchrl.envs.transforms import Transform

INDEX = "index"


def _inverse_is_identity(t: Transform) -> bool:
    """Transform.inv with no inverse keys and the base ``_inv_call``: returns its input."""
    return type(t)._inv_call is Transform._inv_call and not t.in_keys_inv


class LeanReplayBuffer(TensorDictReplayBuffer):
    """TensorDictReplayBuffer whose ``add`` (one transition) and ``sample`` take the lean path
    where this buffer's configuration allows it (module docstring); TorchRL's otherwise."""

    # TensorDictReplayBuffer's constructor; the plan is made at the first call that can use it
    _lean_key: tuple | None = None  # the configuration the lean plan was made for
    _lean_leaves: dict | None = None  # the storage's leaves (all but index), by key

    # ---------------------------------------------------------------- plan
    def _config_key(self) -> tuple:
        st = self._storage
        return (st, getattr(st, "_storage", None), self._writer, self._sampler,
                len(self._transform) if self._transform is not None else 0)

    def lean_reason(self) -> str | None:
        """Why the lean path is not taken now, or None when it is."""
        st, w = self._storage, self._writer
        if type(self) is not LeanReplayBuffer:
            return f"a subclass ({type(self).__name__})"
        if type(st) is not LazyTensorStorage:
            return f"storage {type(st).__name__}, not LazyTensorStorage"
        if not st.initialized:
            return "the storage is not initialized yet"
        if st.ndim != 1 or not isinstance(st._storage, TensorDict):
            return "not a one-dimensional TensorDict storage"
        if st._storage_keys is not None or st._storage.is_locked:
            return "a shared or locked storage"
        if type(w) is not TensorDictRoundRobinWriter or w._track_generations:
            return f"writer {type(w).__name__} (generations tracked: {w._track_generations})"
        if type(self._sampler) is not RandomSampler:
            return f"sampler {type(self._sampler).__name__}, not RandomSampler"
        if self._collate_fn is not _collate_id or self._pin_memory or self._prefetch:
            return "a collate function, pinned memory or prefetching"
        if self._sample_unit is not None or self._is_consuming():
            return "a sample unit or a consuming sampler"
        if self._transform is not None and not all(map(_inverse_is_identity, self._transform.transforms)):
            return "a transform with an inverse"
        if INDEX not in st._storage.keys():
            return "no index entry in the storage"
        return None

    def _lean(self) -> bool:
        key = self._config_key()
        if key != self._lean_key:
            self._lean_key = key
            self._lean_leaves = None
            if self.lean_reason() is None:
                td = self._storage._storage
                self._lean_leaves = {k: td.get(k) for k in td.keys(True, True) if k != INDEX}
                self._lean_index = td.get(INDEX)
                self._lean_keys = sorted(map(str, self._lean_leaves))
        return self._lean_leaves is not None

    def _forget_plan(self) -> None:
        # loading or emptying may replace the storage's tensors: plan again at the next call
        self._lean_key = None
        self._lean_leaves = None

    def loads(self, *args, **kwargs):
        self._forget_plan()
        return super().loads(*args, **kwargs)

    def load_state_dict(self, *args, **kwargs):
        self._forget_plan()
        return super().load_state_dict(*args, **kwargs)

    def empty(self, *args, **kwargs):
        self._forget_plan()
        return super().empty(*args, **kwargs)

    # ---------------------------------------------------------------- add
    def add(self, data: TensorDictBase) -> int:
        if data.batch_dims or self._service_shutdown or not self._lean():
            out = super().add(data)
            self._lean()  # the first add initializes the storage: plan now
            return out
        leaves = self._lean_leaves
        keys = sorted(map(str, data.keys(True, True)))
        if keys != self._lean_keys:
            raise ValueError(f"LeanReplayBuffer.add: the transition's keys are not the storage's; "
                             f"missing {sorted(set(self._lean_keys) - set(keys))}, extra "
                             f"{sorted(set(keys) - set(self._lean_keys))}")
        st, w = self._storage, self._writer
        # TensorDictRoundRobinWriter.add: the cursor first, then the write
        i = w._cursor
        w._cursor = (i + 1) % st.max_size
        w._write_count += 1
        # TensorStorage.set(i, data)
        st._set_last_cursor(i)
        st._len = min(st._len + 1, st.max_size)
        for k, leaf in leaves.items():
            leaf[i] = data.get(k)
        self._lean_index[i] = i
        st._bump_mutation_revision()
        w._mark_update_entities(i)
        self._sampler.add(i)
        self._notify_replay_state_change()
        return i

    # ---------------------------------------------------------------- sample
    def read(self, index: torch.Tensor) -> TensorDict:
        """The storage's rows at ``index``, every entry (``index`` included), no transform:
        ``self.storage[index]``, by leaf where the lean path is taken."""
        if not self._lean():
            return self._storage[index]
        td = TensorDict({k: leaf[index] for k, leaf in self._lean_leaves.items()}, index.shape)
        td.set(INDEX, self._lean_index[index])
        return td

    def sample(self, batch_size: int | None = None, return_info: bool = False, **kwargs) -> Any:
        if (kwargs or return_info or self._service_shutdown or not self._lean()
                or self._sample_dependency is not None or len(self._storage) == 0):
            return super().sample(batch_size, return_info=return_info, **kwargs)
        batch_size = self._batch_size if batch_size is None else batch_size
        if batch_size is None or batch_size != self._batch_size:
            return super().sample(batch_size, **kwargs)  # TorchRL's errors and warnings
        st = self._storage
        index = torch.randint(0, len(st), (batch_size,), generator=st._rng, device=st.device)
        data = TensorDict({k: leaf[index] for k, leaf in self._lean_leaves.items()}, [batch_size])
        # the storage's index entry holds each row's position (the writer writes it): the draw
        data.set(INDEX, index)
        if self._transform is not None and len(self._transform):
            with _set_dispatch_td_nn_modules(True):
                data = self._transform(data)
            data.set(INDEX, index)  # TorchRL sets it after the transforms
        self._increment_counter("_sample_call_count_value", 1)
        self._increment_counter("_sampled_item_count_value", batch_size)
        return data


__all__ = ["LeanReplayBuffer"]
