"""TorchRL's SAC loss with a hand-written forward: the same parameters, keys and losses as
:class:`torchrl.objectives.SACLoss` (v2, twin critics, TD(0) target), computed with plain
tensor ops instead of TensorDict plumbing, ``vmap`` and distribution objects; autograd
differentiates it.

Why: on a CPU with 256x256 networks most of a SAC step is SACLoss' forward and backward, and a
good part of that is overhead around small matrix products. Here the twin critics are one
batched matmul per layer on their stacked parameters, and the tanh-Gaussian's sample and
log-probability are three lines.

It subclasses ``SACLoss``, so the parameter containers (``actor_network_params``, the stacked
``qvalue_network_params``, ``target_qvalue_network_params``, ``log_alpha``), ``SoftUpdate``,
checkpoints and the optimizers built on them are unchanged. At construction it checks, on a
random batch, that its functional networks give what the TorchRL modules give, so an actor or
critic of another structure is refused instead of silently mis-read.

Differences from ``SACLoss``: it does not write ``td_error`` into the input batch (nothing of
ours uses prioritized replay, and writing into the input makes a compiled update recompile);
only ``reduction="mean"``.
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torch.nn import functional as F
from torchrl.objectives import SACLoss, ValueEstimators
from torchrl.objectives.utils import distance_loss

from airl_torchrl.modules.networks import find_obs_norm, normalize_obs
from airl_torchrl.objectives._batch import batch_entry, key_entry, one_row_per_transition

_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)
_NEEDS_MLPS = ("it needs the MLP actor of make_tanh_gaussian_actor and MLP critics on [s, a] "
               "(use SACLoss for other networks)")
_ACTIVATIONS = {"relu": torch.relu, "tanh": torch.tanh, "elu": F.elu, "leaky_relu": F.leaky_relu}


def _layers(params: TensorDictBase, absorbing: bool | None = None):
    """``(norm, layers)`` of a network's parameters: ``layers`` the (weight, bias) of each Linear
    layer in order (leaves come as weight, bias per layer; the construction-time check would
    catch any other order); ``norm`` None, or the (loc, scale, absorbing) of an input
    :class:`~airl_torchrl.modules.networks.ObsNorm`, whose two buffers come first
    (``absorbing``: None when the network has no ObsNorm)."""
    leaves = list(params.values(True, True))  # ~3x cheaper than flatten_keys on every call
    if absorbing is None:
        return None, list(zip(leaves[0::2], leaves[1::2]))
    loc, scale = (t.reshape(-1, t.shape[-1])[0] for t in leaves[:2])  # stacked critics: equal copies
    return (loc, scale, absorbing), list(zip(leaves[2::2], leaves[3::2]))


def _normalized(obs: Tensor, norm) -> Tensor:
    return obs if norm is None else normalize_obs(obs, *norm)


def mlp(x: Tensor, layers: list[tuple[Tensor, Tensor]], act) -> Tensor:
    """A plain MLP: ``act`` between layers, none after the last."""
    for w, b in layers[:-1]:
        x = act(torch.addmm(b, x, w.t()))
    w, b = layers[-1]
    return torch.addmm(b, x, w.t())


def twin_mlp(x: Tensor, layers: list[tuple[Tensor, Tensor]], act) -> Tensor:
    """The stacked critics in one pass: ``x`` is [B, in] (shared) or [N, B, in]; weights are
    [N, out, in]; returns [N, B, out]."""
    n = layers[0][0].shape[0]
    if x.dim() == 2:
        x = x.expand(n, *x.shape)
    for w, b in layers[:-1]:
        x = act(torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2)))
    w, b = layers[-1]
    return torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))


class FastSACLoss(SACLoss):
    """``SACLoss`` (same constructor) with a hand-written forward for our MLP actor
    (:func:`~airl_torchrl.modules.networks.make_tanh_gaussian_actor`) and MLP critics on
    ``[s, a]`` (:func:`~airl_torchrl.modules.networks.make_qvalue`).

    Losses, per batch of B transitions (alpha = exp(log_alpha), held constant in each):
      y = r + gamma (1 - terminated) * min_i [Q'_i(s', a') - alpha log pi(a'|s')], a' ~ pi(.|s')
      loss_qvalue = mean_B sum_i l(Q_i(s, a), y)    (l: loss_function, e.g. (Q - y)^2 for "l2")
      loss_actor  = mean_B [alpha log pi(a~|s) - min_i Q_i(s, a~)], Q detached, a~ ~ pi(.|s)
      loss_alpha  = mean_B [-log_alpha (log pi(a~|s) + target_entropy)]
    log pi of the tanh-squashed Gaussian includes the tanh (and bounds) correction.
    """

    def __init__(self, *args, activation: str = "relu", obs_key: str | None = None,
                 scale_mapping_bias: float = 1.0, scale_lb: float = 1e-4, **kwargs):
        super().__init__(*args, **kwargs)
        if activation not in _ACTIVATIONS:
            raise ValueError(f"unknown activation {activation!r}; choose from {sorted(_ACTIVATIONS)}")
        if self.reduction != "mean":
            raise ValueError("FastSACLoss supports reduction='mean' only")
        self._act = _ACTIVATIONS[activation]
        # the observation the actor reads (its module's first in_key) unless given
        self.obs_key = obs_key if obs_key is not None else self.actor_network.in_keys[0]
        # biased_softplus(bias, min_val=0.01) followed by clamp_min(scale_lb)
        self._sp_min = 0.01
        self._sp_shift = float(math.log(math.expm1(scale_mapping_bias - self._sp_min)))
        self.scale_lb = scale_lb
        action_spec = self._action_spec_of_actor()
        low, high = action_spec.space.low, action_spec.space.high
        self.register_buffer("_act_loc", ((high + low) / 2).float(), persistent=False)
        self.register_buffer("_act_scale", ((high - low) / 2).float(), persistent=False)
        # input normalisation of each network: None (raw) or its absorbing flag
        norms = (find_obs_norm(self.actor_network), find_obs_norm(self.qvalue_network))
        self._actor_norm, self._critic_norm = (None if n is None else n.absorbing for n in norms)
        with torch.random.fork_rng(devices=[]):  # the check leaves the run's RNG stream alone
            torch.manual_seed(0)
            try:
                self._check_matches_modules(action_spec, self.tensor_keys.action)
            except (RuntimeError, KeyError, IndexError) as e:  # networks read another way
                raise ValueError(f"FastSACLoss: {_NEEDS_MLPS} ({type(e).__name__}: "
                                 f"{str(e).splitlines()[0]})") from e

    def _action_spec_of_actor(self):
        spec = getattr(self.actor_network, "spec", None)
        action = spec.get(self.tensor_keys.action, None) if spec is not None else None
        if action is None:
            raise ValueError("FastSACLoss needs an actor whose spec holds the action bounds")
        return action

    def make_value_estimator(self, value_type=None, **hyperparams):
        if value_type not in (None, ValueEstimators.TD0):
            raise ValueError(f"FastSACLoss computes the TD(0) target only, got {value_type}")
        return super().make_value_estimator(value_type, **hyperparams)

    # ------------------------------------------------------------------ functional networks
    def actor_net(self):
        """``(norm, layers)`` of the actor (see :func:`_layers`)."""
        return _layers(self.actor_network_params, self._actor_norm)

    def gaussian(self, obs: Tensor, net=None) -> tuple[Tensor, Tensor]:
        """The pre-tanh Gaussian's (mu, sigma) at s (``net``: :meth:`actor_net`, read if None)."""
        norm, layers = net or self.actor_net()
        out = mlp(_normalized(obs, norm), layers, self._act)
        loc, raw_scale = out.chunk(2, -1)
        return loc, self._scale(raw_scale + self._sp_shift)[1]

    def _scale(self, shifted_raw: Tensor) -> tuple[Tensor, Tensor]:
        """biased_softplus then clamp_min(scale_lb): (sigma before the clamp, sigma)."""
        free = F.softplus(shifted_raw) + self._sp_min
        return free, free.clamp_min(self.scale_lb)

    def _squash(self, loc: Tensor, scale: Tensor, eps: Tensor):
        """z = mu + sigma eps, tanh(z), the action a = tanh(z) scale_a + loc_a (kept off the bounds,
        as SafeTanh) and log pi(a|s) = log N(z; mu, sigma) - log|d tanh(z)/dz| - log scale_a."""
        z = loc + scale * eps
        tanh_z = torch.tanh(z)
        log_prob = (-0.5 * eps.pow(2) - scale.log() - _LOG_SQRT_2PI
                    - 2.0 * (math.log(2.0) - z - F.softplus(-2.0 * z))
                    - self._act_scale.log()).sum(-1)
        return tanh_z, self._action(tanh_z), log_prob

    def _action(self, tanh_z: Tensor) -> Tensor:
        """a = tanh(z) scale_a + loc_a, tanh(z) kept off +-1 (as SafeTanh)."""
        res = torch.finfo(tanh_z.dtype).resolution
        return tanh_z.clamp(-1 + res, 1 - res) * self._act_scale + self._act_loc

    def policy(self, obs: Tensor, eps: Tensor | None = None, net=None) -> tuple[Tensor, Tensor]:
        """a ~ pi(.|s) (reparameterised with ``eps``, drawn when None) and log pi(a|s)."""
        loc, scale = self.gaussian(obs, net)
        if eps is None:
            eps = torch.empty_like(loc).normal_()
        return self._squash(loc, scale, eps)[1:]

    @torch.no_grad()
    def log_prob(self, obs: Tensor, action: Tensor) -> Tensor:
        """log pi(a|s) of given actions (AIRL's discriminator scores expert and policy actions):
        u = (a - loc_a) / scale_a, z = atanh(u),
        log pi = sum_j [log N(z_j; mu_j, sigma_j) - log(1 - u_j^2) - log scale_a_j].
        Actions must lie strictly inside the bounds (AIRLLoss clamps them first)."""
        batch = obs.shape[:-1]
        loc, scale = self.gaussian(obs.reshape(-1, obs.shape[-1]))  # addmm wants 2-D
        u = (action.reshape(loc.shape) - self._act_loc) / self._act_scale
        z = torch.atanh(u)
        return (-0.5 * ((z - loc) / scale).pow(2) - scale.log() - _LOG_SQRT_2PI
                - torch.log1p(-u.pow(2)) - self._act_scale.log()).sum(-1).reshape(batch)

    def q_values(self, obs: Tensor, action: Tensor, params: TensorDictBase | tuple) -> Tensor:
        """Q_i(s, a) of every stacked critic: [N, B] (``params``: stacked parameters or their
        ``(norm, layers)``)."""
        norm, layers = params if isinstance(params, tuple) else _layers(params, self._critic_norm)
        return twin_mlp(torch.cat([_normalized(obs, norm), action], -1), layers, self._act).squeeze(-1)

    def _check_matches_modules(self, action_spec, action_key) -> None:
        n_obs = self.actor_net()[1][0][0].shape[-1]
        obs = torch.randn(5, n_obs, device=self._act_loc.device)
        td = TensorDict({self.obs_key: obs}, [5])
        with torch.no_grad(), self.actor_network_params.to_module(self.actor_network):
            dist = self.actor_network.get_dist(td)
        eps = torch.randn(5, int(action_spec.shape[-1]), device=obs.device)
        with torch.no_grad():
            mine_a, mine_lp = self.policy(obs, eps)
            loc, scale = td.get("loc"), td.get("scale")
            ref_z = loc + scale * eps
            ref_a = dist.transforms[0](ref_z)
            ref_lp = (torch.distributions.Normal(loc, scale).log_prob(ref_z)
                      - dist.transforms[0].log_abs_det_jacobian(ref_z, ref_a)).sum(-1)
            params0 = self.qvalue_network_params[0]
            with params0.to_module(self.qvalue_network):
                q_td = self.qvalue_network(TensorDict({self.obs_key: obs, action_key: ref_a}, [5]))
            ref_q = q_td.get(self.tensor_keys.state_action_value).squeeze(-1)
            mine_q = self.q_values(obs, ref_a, self.qvalue_network_params)[0]
        for name, a, b in (("action", mine_a, ref_a), ("log-probability", mine_lp, ref_lp),
                           ("Q-value", mine_q, ref_q)):
            if a.shape != b.shape or not torch.allclose(a, b, atol=1e-4, rtol=1e-4):
                raise ValueError(f"FastSACLoss: its {name} differs from the TorchRL module's; "
                                 f"{_NEEDS_MLPS}")

    # ------------------------------------------------------------------ the update's losses
    def _read(self, tensordict: TensorDictBase) -> tuple[Tensor, ...]:
        """(s, a, s', r, terminated) of a batch, one row per transition (r and terminated
        [B]); a missing entry is named."""
        td = one_row_per_transition(tensordict)
        next_key = ("next", self.obs_key) if isinstance(self.obs_key, str) else ("next", *self.obs_key)
        obs = batch_entry(self, td, self.obs_key, "the observation, obs_key")
        next_obs = batch_entry(self, td, next_key, "the next observation, obs_key under next")
        action = key_entry(self, td, "action")
        reward, terminated = (key_entry(self, td, name, under_next=True)
                              for name in ("reward", "terminated"))
        return obs, action, next_obs, reward.reshape(-1), terminated.reshape(-1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs, action, next_obs, reward, terminated = self._read(tensordict)
        alpha = self._alpha
        gamma = self.value_estimator.gamma
        actor = self.actor_net()
        critics = _layers(self.qvalue_network_params, self._critic_norm)
        with torch.no_grad():  # same draw order as SACLoss: next state first, then the state
            next_action, next_log_prob = self.policy(next_obs, net=actor)
            next_q = self.q_values(next_obs, next_action,
                                   self.target_qvalue_network_params)
            next_v = (next_q - alpha * next_log_prob).min(0)[0]
            y = reward + gamma * (~terminated).to(next_v.dtype) * next_v
        q = self.q_values(obs, action, critics)
        loss_qvalue = distance_loss(q, y.expand_as(q), loss_function=self.loss_function).sum(0).mean()

        new_action, log_prob = self.policy(obs, net=actor)
        q_new = self.q_values(obs, new_action,
                              (critics[0], [(w.detach(), b.detach()) for w, b in critics[1]]))
        loss_actor = (alpha * log_prob - q_new.min(0)[0]).mean()
        log_prob = log_prob.detach()
        if self.target_entropy is not None:
            loss_alpha = (-self.log_alpha * (log_prob + self.target_entropy)).mean()
        else:
            loss_alpha = torch.zeros((), device=log_prob.device)
        return TensorDict({"loss_actor": loss_actor, "loss_qvalue": loss_qvalue,
                           "loss_alpha": loss_alpha, "alpha": alpha,
                           "entropy": -log_prob.mean()}, [])


__all__ = ["FastSACLoss"]
