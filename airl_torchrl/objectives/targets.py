"""Soft target updates as one fused kernel."""
from __future__ import annotations

import torch
from torchrl.objectives import SoftUpdate


class ForeachSoftUpdate(SoftUpdate):
    """TorchRL's :class:`~torchrl.objectives.SoftUpdate` (theta' <- theta' + tau (theta - theta'),
    the same ``lerp_`` to the bit), over every target leaf in one ``_foreach_lerp_`` call:
    TorchRL's steps each parameter group's TensorDict leaf by leaf, ~5x slower per update for
    SAC's twin critics on a CPU (docs/performance_log.md, thirteenth session)."""

    @property
    def tau(self) -> float:
        return 1 - self.eps

    def pairs(self) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """(targets, sources): every target leaf and its source, in one order."""
        for name in self._target_names:  # as TorchRL: touching them keeps the targets in sync
            getattr(self.loss_module, name)
        targets, sources = [], []
        for key, source in self._sources.items():
            target = self._targets.get(f"target_{key}")
            if target.requires_grad:
                raise RuntimeError("the target parameter is part of a graph.")
            for leaf in source.keys(True, True):
                targets.append(target.get(leaf).data)
                sources.append(source.get(leaf).data)
        return targets, sources

    def step(self) -> None:
        if not self.initialized:
            return super().step()  # raises TorchRL's error
        torch._foreach_lerp_(*self.pairs(), self.tau)


__all__ = ["ForeachSoftUpdate"]
