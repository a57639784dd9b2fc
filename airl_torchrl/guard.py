"""Divergence guard: a non-finite reward, loss, gradient norm or parameter stops the run with an
error naming the quantity, the loss module and the update, before the bad step is applied
where that is possible (rewards, losses, gradients), so the state saved is the last good one."""
from __future__ import annotations

from typing import Iterable, Mapping, Sequence

import torch


class DivergenceError(RuntimeError):
    def __init__(self, quantity: str, module: str, update: int, state_is_good: bool = True):
        self.quantity, self.module, self.update = quantity, module, update
        self.state_is_good = state_is_good
        self.env_step: int | None = None
        self.saved: str | None = None
        super().__init__(self._message())

    def _message(self) -> str:
        where = f" at env step {self.env_step}" if self.env_step is not None else ""
        saved = f"; last good state: {self.saved}" if self.saved else ""
        return (f"non-finite {self.quantity} in {self.module} at update {self.update}{where}"
                f"{saved}")

    def locate(self, env_step: int, saved: str) -> "DivergenceError":
        self.env_step, self.saved = env_step, saved
        self.args = (self._message(),)
        return self


def check_finite(quantity: str, value: torch.Tensor, module: str, update: int,
                 state_is_good: bool = True) -> None:
    if not bool(torch.isfinite(value).all()):
        raise DivergenceError(quantity, module, update, state_is_good)


def check_all_finite(named: dict[str, torch.Tensor], module: str, update: int,
                     state_is_good: bool = True) -> None:
    """:func:`check_finite` of several scalars with one host sync (one check per update, not one
    per quantity); on failure the error names the first non-finite one."""
    if not named:
        return
    finite = torch.isfinite(torch.stack([v.detach().reshape(()) for v in named.values()]))
    if not bool(finite.all()):
        quantity = next(k for k, ok in zip(named, finite.tolist()) if not ok)
        raise DivergenceError(quantity, module, update, state_is_good)


def grad_norm(params: Iterable[torch.Tensor]) -> torch.Tensor:
    """The global L2 norm of the gradients (one fused kernel per tensor list, no concatenation)."""
    grads = [p.grad for p in params if p.grad is not None]
    return torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads))) if grads else torch.zeros(())


def norm_of(tensors: Iterable[torch.Tensor]) -> torch.Tensor:
    """The global L2 norm of ``tensors``: finite exactly when every entry is (short of overflow),
    so one check covers all parameters of an optimizer."""
    tensors = [t.detach() for t in tensors]
    return torch.linalg.vector_norm(torch.stack(torch._foreach_norm(tensors))) if tensors else torch.zeros(())


def optimizer_params(optimizer: torch.optim.Optimizer) -> list[torch.Tensor]:
    return [p for group in optimizer.param_groups for p in group["params"]]


def check_losses_and_grads(losses: Mapping[str, torch.Tensor],
                           params_of: Mapping[str, Sequence[torch.Tensor]], module: str,
                           update: int) -> None:
    """Every loss and the gradient norm of each named parameter group, with one host sync (the
    check before an optimizer step)."""
    check_all_finite({**losses, **{f"gradient norm of {name}": grad_norm(params)
                                   for name, params in params_of.items()}}, module, update)
