"""Adam's step and the divergence guard as tensor ops, for a compiled update.

With ``agent.compile`` (or ``discriminator.compile``) and the written-out gradients, the whole
update is one graph: the losses and their gradients, then :func:`guarded_adam_step`, then the
soft target update. Eagerly, each update instead syncs with the host to check the losses and
gradients, runs each optimizer's ``step()`` (Python overhead around a small fused kernel) and
syncs again to check the parameters: ~1 ms of a ~4 ms SAC update on a CPU
(docs/performance_log.md, thirteenth session).

The step is ``torch.optim.Adam``'s (no weight decay, no amsgrad), on the optimizer's own state
tensors (``step``, ``exp_avg``, ``exp_avg_sq``), so checkpoints and resuming are unchanged. It
is applied only if every loss, every gradient and every new parameter is finite; otherwise
nothing changes (parameters, moments, step counters, targets) and the caller raises after one
host sync, with the state still good.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor


def check_guardable(optimizer: torch.optim.Optimizer) -> None:
    """Raise unless ``optimizer`` is an Adam whose options :func:`guarded_adam_step` implements."""
    if type(optimizer) is not torch.optim.Adam:
        raise ValueError(f"the compiled update steps torch.optim.Adam, got {type(optimizer).__name__}")
    if len(optimizer.param_groups) != 1:
        raise ValueError("the compiled update steps optimizers of one parameter group")
    group = optimizer.param_groups[0]
    unsupported = {k: group[k] for k in ("weight_decay", "amsgrad", "maximize", "differentiable")
                   if group.get(k)}
    if unsupported:
        raise ValueError(f"the compiled update implements plain Adam; this optimizer has {unsupported}")


@torch.no_grad()
def init_adam_state(optimizer: torch.optim.Optimizer) -> None:
    """Create the state Adam creates on its first step (outside the compiled graph: the graph
    reads and writes these tensors, it does not make them)."""
    for group in optimizer.param_groups:
        fused = bool(group.get("fused"))
        for p in group["params"]:
            if p not in optimizer.state or not optimizer.state[p]:
                optimizer.state[p] = {
                    "step": torch.zeros((), dtype=torch.float32, device=p.device if fused else "cpu"),
                    "exp_avg": torch.zeros_like(p, memory_format=torch.preserve_format),
                    "exp_avg_sq": torch.zeros_like(p, memory_format=torch.preserve_format)}


def lr_tensors(optimizers: Sequence[torch.optim.Optimizer]) -> list[Tensor]:
    """Each optimizer's learning rate as a 0-dim tensor: an input of the compiled graph, so a
    scheduled lr does not recompile it."""
    return [torch.tensor(float(o.param_groups[0]["lr"])) for o in optimizers]


def adam_groups(optimizers: Sequence[torch.optim.Optimizer]) -> list[tuple]:
    """What :func:`guarded_adam_step` reads of each optimizer, gathered outside the graph (the
    graph then guards on tensors and constant betas / eps, not on the optimizers' dicts, whose
    changing ``lr`` would recompile it): (params, steps, exp_avgs, exp_avg_sqs, beta1, beta2,
    eps). Call :func:`init_adam_state` first."""
    out = []
    for optimizer in optimizers:
        group = optimizer.param_groups[0]
        params = list(group["params"])
        states = [optimizer.state[p] for p in params]
        out.append((params, [s["step"] for s in states], [s["exp_avg"] for s in states],
                    [s["exp_avg_sq"] for s in states], *group["betas"], group["eps"]))
    return out


def adam_inputs(optimizers: Sequence[torch.optim.Optimizer]) -> tuple[list[tuple], list[Tensor]]:
    """(:func:`adam_groups`, :func:`lr_tensors`) of ``optimizers``, their state made first: what
    a compiled update passes to :func:`guarded_adam_step`."""
    for optimizer in optimizers:
        init_adam_state(optimizer)
    return adam_groups(optimizers), lr_tensors(optimizers)


def guarded_adam_step(groups: Sequence[tuple], lrs: Sequence[Tensor],
                      checked: Sequence[Tensor]) -> Tensor:
    """One Adam step of each of :func:`adam_groups`' groups (learning rates ``lrs`` from
    :func:`lr_tensors`), applied only where ``checked`` (the losses), every gradient and every
    new parameter are finite. Returns that flag (0-dim bool). Meant to run under
    ``torch.compile``; eagerly it gives the same numbers. Parameters without a gradient are
    left alone."""
    ok = torch.stack([torch.isfinite(x).all() for x in checked]).all()
    updates = []
    for (params, steps, exp_avgs, exp_avg_sqs, beta1, beta2, eps), lr in zip(groups, lrs):
        for p, step_t, m, v in zip(params, steps, exp_avgs, exp_avg_sqs):
            g = p.grad
            if g is None:  # no gradient: left alone, as torch.optim does
                continue
            step = step_t + 1
            exp_avg = torch.lerp(m, g, 1 - beta1)
            exp_avg_sq = v * beta2 + (1 - beta2) * g * g
            bias_correction1 = 1 - beta1 ** step
            bias_correction2_sqrt = (1 - beta2 ** step).sqrt()
            denom = exp_avg_sq.sqrt() / bias_correction2_sqrt + eps
            new_p = p - (lr / bias_correction1) * exp_avg / denom
            ok = ok & torch.isfinite(g).all() & torch.isfinite(new_p).all()
            updates.append(((p, step_t, m, v), (new_p, step, exp_avg, exp_avg_sq)))
    with torch.no_grad():
        for olds, news in updates:
            for old, new in zip(olds, news):
                old.copy_(torch.where(ok, new, old))
    return ok


def guarded_lerp_(targets: Sequence[Tensor], sources: Sequence[Tensor], weight: float,
                  ok: Tensor) -> None:
    """The soft target update theta' <- theta' + weight (theta - theta'), only where ``ok``."""
    w = torch.where(ok, weight, 0.0)
    with torch.no_grad():
        for t, s in zip(targets, sources):
            t.lerp_(s, w)


__all__ = ["check_guardable", "init_adam_state", "lr_tensors", "adam_groups", "adam_inputs",
           "guarded_adam_step", "guarded_lerp_"]
