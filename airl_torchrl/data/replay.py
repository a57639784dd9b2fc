"""The replay buffers of the training loop: TorchRL's, one kind for every stage."""
from __future__ import annotations

import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Transform


def make_replay_buffer(capacity: int, batch_size: int, device: str | torch.device = "cpu",
                       transform: Transform | None = None) -> TensorDictReplayBuffer:
    """A uniform TorchRL buffer of ``capacity`` transitions over a ``LazyTensorStorage`` (its
    leaves are allocated on the first write); ``transform`` runs on every sampled batch."""
    return TensorDictReplayBuffer(storage=LazyTensorStorage(capacity, device=device),
                                  batch_size=batch_size, transform=transform)


__all__ = ["make_replay_buffer"]
