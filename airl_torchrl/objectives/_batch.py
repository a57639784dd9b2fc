"""Reading a loss's inputs from a batch, with errors that name what is missing."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey


def _path(key: NestedKey) -> str:
    return "/".join(key) if isinstance(key, tuple) else key


def batch_entry(owner: object, td: TensorDictBase, key: NestedKey, what: str
                ) -> torch.Tensor | TensorDictBase:
    """``td[key]``, or a KeyError naming the key, ``what`` it is, and the keys ``td`` has."""
    value = td.get(key, None)
    if value is None:
        _missing(owner, td, key, what)
    return value


def _missing(owner: object, td: TensorDictBase, key: NestedKey, what: str) -> None:
    has = ", ".join(sorted(_path(x) for x in td.keys(True, True)))
    raise KeyError(f"{type(owner).__name__}: the batch has no entry {_path(key)} ({what}); "
                   f"it has: {has}")


def key_entry(loss, td: TensorDictBase, name: str, under_next: bool = False
              ) -> torch.Tensor | TensorDictBase:
    """The entry of ``loss.tensor_keys.<name>`` (a TorchRL loss' declared key), read under
    ``"next"`` where the loss reads it there (SAC's reward and terminated)."""
    key = getattr(loss.tensor_keys, name)
    if under_next:
        key = ("next", *key) if isinstance(key, tuple) else ("next", key)
    value = td.get(key, None)
    if value is None:  # the message is built only when it is needed (this runs every update)
        where = " under next" if under_next else ""
        _missing(loss, td, key, f"the {name} key{where}; rename it with set_keys({name}=...)")
    return value


def one_row_per_transition(td: TensorDictBase) -> TensorDictBase:
    """A collector's [envs, time] batch (or one unbatched transition) as a 1-D batch."""
    return td if td.batch_dims == 1 else td.reshape(-1)
