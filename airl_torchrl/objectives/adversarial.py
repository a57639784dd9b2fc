"""What AIRL's and DAC's discriminator losses share: binary cross-entropy on logits with the
**expert labelled 1 and the policy 0**, and a DAC-style gradient penalty.

Eq. 3.4 of the thesis prints the labels the other way round; with D = exp(f)/(exp(f) + pi) the
expert must be labelled 1 for f to become a reward (the thesis' own eq. 3.5 assumes it).

Input: a TensorDict with an ``"expert"`` and a ``"policy"`` sub-TensorDict of the same batch
size, each a batch of TED transitions (``observation``, ``action``, ``("next", "observation")``,
``("next", "terminated")``; the expert's optional ``weight`` weighs its BCE terms, e.g. DAC's
1/subsampling for absorbing transitions).

Gradient penalty (Gulrajani et al. 2017, as in DAC): with x = the discriminator's inputs and
x_hat = alpha x_E + (1 - alpha) x_pi, alpha ~ U(0, 1) per sample,
    L_gp = lambda * E[(||grad_x_hat score(x_hat)||_2 - c)^2],
with c = ``gp_center``: 1 (the default: DAC's one-centred penalty, which the thesis follows)
or 0 (the zero-centred "0-GP" of Thanh-Tung et al. 2019 on the same interpolates; not in the
thesis: with c = 1 the score is asked for a slope of about 1 at the expert's states too, so a
state-only r_psi need not peak where the expert dwells). score is the trainable part of the
logit (DAC: the MLP; AIRL: f), and the gradient is taken in the discriminator's normalised
input coordinates when it normalises (``input_scales``). The input gradient is
``torch.func.grad``'s: the same value as ``autograd.grad(..., create_graph=True)``, and
``torch.compile`` traces it (it cannot trace the double backward), so a compiled
discriminator update keeps the penalty.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives import LossModule

from airl_torchrl.objectives._batch import key_entry


def _tup(key: NestedKey) -> tuple:
    return key if isinstance(key, tuple) else (key,)


def check_gp_center(gp_center) -> None:
    if gp_center not in (0, 1):
        raise ValueError(f"gp_center must be 1 (one-centred, DAC's) or 0 (zero-centred), "
                         f"got {gp_center}")


class AdversarialLoss(LossModule):
    """Base of :class:`~airl_torchrl.objectives.AIRLLoss` and :class:`~airl_torchrl.objectives.DACLoss`."""

    @dataclass
    class _AcceptedKeys:
        expert: NestedKey = "expert"
        policy: NestedKey = "policy"
        observation: NestedKey = "observation"
        action: NestedKey = "action"
        next_observation: NestedKey = ("next", "observation")
        terminated: NestedKey = ("next", "terminated")
        weight: NestedKey = "weight"

    default_keys = _AcceptedKeys
    out_keys = ["loss_discriminator", "loss_gradient_penalty", "accuracy_expert",
                "accuracy_policy", "d_expert", "d_policy"]

    def __init__(self, discriminator: nn.Module, *, gp_weight: float = 10.0,
                 gp_center: float = 1.0):
        super().__init__()
        if gp_weight < 0:
            raise ValueError(f"gp_weight must be >= 0, got {gp_weight}")
        check_gp_center(gp_center)
        self.discriminator = discriminator
        self.gp_weight, self.gp_center = float(gp_weight), float(gp_center)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self) -> list:
        k = self.tensor_keys
        per = [k.observation, k.action, k.next_observation, k.terminated]
        return [(k.expert, *_tup(x)) for x in per] + [(k.policy, *_tup(x)) for x in per]

    # subclasses: log pi(a|s) of the current generator (AIRL) or 0 (DAC)
    def log_pi(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor | float:
        return 0.0

    # what the score reads beside (s, a): AIRL's f reads s' and the terminal flag, DAC's D(s, a)
    # neither (absent, they are taken as not terminal)
    uses_next_observation = True
    uses_terminated = True

    def _entry(self, td: TensorDictBase, name: str) -> torch.Tensor | TensorDictBase:
        return key_entry(self, td, name)

    def _unpack(self, td: TensorDictBase, score: bool = True):
        """(the discriminator's inputs, the terminal flags [..., 1]) of a batch; only (s, a)
        are required unless ``score`` needs s' and the flags (AIRL's f)."""
        k = self.tensor_keys
        obs, act = self._entry(td, "observation"), self._entry(td, "action")
        nobs = (self._entry(td, "next_observation") if score and self.uses_next_observation
                else td.get(k.next_observation, None))
        terminated = (self._entry(td, "terminated") if score and self.uses_terminated
                      else td.get(k.terminated, None))
        if terminated is None:
            terminated = torch.zeros(*obs.shape[:-1], 1, dtype=torch.bool, device=obs.device)
        self._check_inputs(obs, act, nobs, terminated)
        if terminated.dim() == obs.dim() - 1:  # [B] flags as [B, 1]: a bare [B] would
            terminated = terminated.unsqueeze(-1)  # broadcast against the [B, 1] scores
        return self.discriminator.inputs(obs, act, nobs), terminated

    def _param_dtype(self) -> torch.dtype:
        # one parameter held outside the module's registry (walking parameters() each update
        # costs ~20 us); .to(dtype) converts it in place, so its dtype stays the module's
        ref = self.__dict__.get("_dtype_ref")
        if ref is None:
            ref = self.__dict__["_dtype_ref"] = next(self.discriminator.parameters())
        return ref.dtype

    def _check_inputs(self, obs, act, nobs, terminated) -> None:
        """Clear errors for what would otherwise fail deep in a matrix product, or broadcast
        silently (a [B, 1] action against a 2-D action space, a [B] weight against [B, 1])."""
        name, disc, batch = type(self).__name__, self.discriminator, obs.shape[:-1]
        obs_dim, act_dim = getattr(disc, "obs_dim", None), getattr(disc, "act_dim", None)
        for what, x, dim in (("observation", obs, obs_dim), ("action", act, act_dim),
                             ("next_observation", nobs, obs_dim)):
            if x is None:
                continue
            shape = x.shape
            if not shape or (dim is not None and shape[-1] != dim):
                raise ValueError(f"{name}: {what} must end in {dim} features (the "
                                 f"discriminator's), got shape {tuple(shape)}")
            if shape[:-1] != batch:
                raise ValueError(f"{name}: {what} has batch shape {tuple(shape[:-1])}, the "
                                 f"observation {tuple(batch)}")
        dtype = self._param_dtype()
        if obs.dtype != dtype or act.dtype != dtype:
            raise TypeError(f"{name}: observations and actions must be {dtype} like the "
                            f"discriminator, got {obs.dtype} and {act.dtype} (cast the data, "
                            f"e.g. td.float())")
        if terminated.shape != batch + (1,) and terminated.shape != batch:
            raise ValueError(f"{name}: terminated must have shape {tuple(batch) + (1,)}"
                             f", got {tuple(terminated.shape)}")

    def _logits(self, inputs, terminated, log_pi=None) -> torch.Tensor:
        """logit D = score - log pi(a|s) (DAC: log pi = 0) of the discriminator's inputs; log pi
        of the current generator unless given."""
        if log_pi is None:
            log_pi = self.log_pi(inputs[0], inputs[1])
        return self.discriminator.score(*inputs, terminated) - log_pi

    def logits(self, td: TensorDictBase) -> torch.Tensor:
        """logit D for a batch of transitions."""
        return self._logits(*self._unpack(td))

    def gradient_penalty(self, inputs_e, inputs_p, term_e, term_p) -> torch.Tensor:
        alpha = torch.rand(inputs_e[0].shape[0], 1, device=inputs_e[0].device)
        terminated = torch.where(alpha > 0.5, term_e, term_p)  # flags of the nearer end
        # a mix nearer an absorbing end (indicator > 0.5) is read as absorbing too, like its
        # flags: with normalize_obs its state is then not normalised
        mix = [(alpha * xe + (1 - alpha) * xp).detach() for xe, xp in zip(inputs_e, inputs_p)]
        # rows are independent, so the gradient of the summed score is each row's own
        grads = torch.func.grad(lambda *x: self.discriminator.score(*x, terminated).sum(),
                                argnums=tuple(range(len(mix))))(*mix)
        # in the discriminator's normalised coordinates, where it has them (chain rule)
        input_scales = getattr(self.discriminator, "input_scales", None)
        scales = input_scales(*mix) if input_scales is not None else (1.0,) * len(grads)
        # inputs the score does not use (the action of a state-only r_psi) have zero gradient
        norm = torch.sqrt(sum((g * s).pow(2).sum(-1) for g, s in zip(grads, scales)) + 1e-12)
        return self.gp_weight * (norm - self.gp_center).pow(2).mean()

    def _halves(self, tensordict: TensorDictBase):
        """(expert batch, its inputs and flags, the policy's inputs and flags, both halves'
        inputs concatenated: one discriminator and one log pi pass for the two)."""
        expert, policy = self._entry(tensordict, "expert"), self._entry(tensordict, "policy")
        halves = []
        for half in (expert, policy):
            inputs, terminated = self._unpack(half)
            # one row per transition: a collector's [envs, time] batch is flattened
            if inputs[0].dim() != 2:
                inputs = [x.reshape(-1, x.shape[-1]) for x in inputs]
                terminated = terminated.reshape(-1, 1)
            halves.append((inputs, terminated))
        (inputs_e, term_e), (inputs_p, term_p) = halves
        if inputs_e[0].shape[0] != inputs_p[0].shape[0]:
            raise ValueError(f"expert and policy batches must have the same size, got "
                             f"{tuple(expert.batch_size)} and {tuple(policy.batch_size)}")
        both = [torch.cat([xe, xp]) for xe, xp in zip(inputs_e, inputs_p)]
        return expert, inputs_e, term_e, inputs_p, term_p, both

    def _expert_weight(self, expert: TensorDictBase, rows: int) -> torch.Tensor | None:
        """The expert's per-transition weight as a [rows, 1] column (None: unweighted)."""
        w = expert.get(self.tensor_keys.weight, None)
        if w is None:
            return None
        if w.numel() != rows:
            raise ValueError(f"{type(self).__name__}: the expert's weight must have one entry "
                             f"per transition ({rows}), got shape {tuple(w.shape)}")
        return w.reshape(rows, 1)

    def _log_pi_both(self, both, n_expert: int, policy: TensorDictBase):
        """log pi of both halves' actions (expert rows first), for D's logit."""
        return self.log_pi(both[0], both[1])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        expert, inputs_e, term_e, inputs_p, term_p, both = self._halves(tensordict)
        n_e = inputs_e[0].shape[0]
        logit = self._logits(both, torch.cat([term_e, term_p]),
                             self._log_pi_both(both, n_e, self._entry(tensordict, "policy")))
        logit_e, logit_p = logit.split([n_e, inputs_p[0].shape[0]])
        bce_e = F.binary_cross_entropy_with_logits(logit_e, torch.ones_like(logit_e), reduction="none")
        bce_p = F.binary_cross_entropy_with_logits(logit_p, torch.zeros_like(logit_p), reduction="none")
        w = self._expert_weight(expert, logit_e.shape[0])
        loss = (bce_e * w).mean() + bce_p.mean() if w is not None else bce_e.mean() + bce_p.mean()
        gp = (self.gradient_penalty(inputs_e, inputs_p, term_e, term_p) if self.gp_weight > 0
              else torch.zeros((), device=logit_e.device))
        return TensorDict({"loss_discriminator": loss, "loss_gradient_penalty": gp,
                           **self._diagnostics(logit_e, logit_p)}, [])

    @staticmethod
    @torch.no_grad()
    def _diagnostics(logit_e, logit_p) -> dict:
        return {"accuracy_expert": (logit_e > 0).float().mean(),
                "accuracy_policy": (logit_p < 0).float().mean(),
                "d_expert": torch.sigmoid(logit_e).mean(), "d_policy": torch.sigmoid(logit_p).mean()}
