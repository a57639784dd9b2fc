"""TorchRL's SAC loss with a hand-written forward: the same parameters, keys and losses as
:class:`torchrl.objectives.SACLoss` (v2, twin critics, TD(0) target), computed with plain
tensor ops instead of TensorDict plumbing, ``vmap`` and distribution objects.

Why: on a CPU with 256x256 networks, about 80% of a SAC step is SACLoss' forward and backward,
and a good part of that is overhead around small matrix products (docs/performance.md). Here
the twin critics are one batched matmul per layer on their stacked parameters, and the
tanh-Gaussian's sample and log-probability are three lines.

It subclasses ``SACLoss``, so the parameter containers (``actor_network_params``, the stacked
``qvalue_network_params``, ``target_qvalue_network_params``, ``log_alpha``), ``SoftUpdate``,
checkpoints and the optimizers built on them are unchanged. At construction it checks, on a
random batch, that its functional networks give what the TorchRL modules give, so an actor or
critic of another structure is refused instead of silently mis-read.

Under bf16 autocast (``AgentConfig.bf16``) the hidden layers run in bfloat16 and the output
layers (Q-values, the Gaussian's parameters) in float32.

:meth:`FastSACLoss.forward_backward` computes the same losses and sets their gradients derived by
hand, without autograd (``AgentConfig.backward="manual"``, the recipes' default): autograd's
gradients to float rounding (tests/test_manual_backward.py), ~1.15x faster per update on a CPU,
~1.2-1.5x with bf16 hidden layers (docs/performance_log.md, twelfth session).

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

from airl_torchrl.modules.networks import accumulate_grad, find_obs_norm, normalize_obs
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


def _last_layer_fp32(x: Tensor, w: Tensor, b: Tensor, op) -> Tensor:
    """The output layer in float32 even under bf16 autocast: Q-values and the Gaussian's
    parameters keep fp32 precision (bf16 rounds a Q of 300 by ~1); the layer is tiny."""
    if torch.is_autocast_enabled(x.device.type):
        with torch.autocast(x.device.type, enabled=False):
            return op(b.float(), x.float(), w.float())
    return op(b, x, w)


def mlp(x: Tensor, layers: list[tuple[Tensor, Tensor]], act) -> Tensor:
    """A plain MLP: ``act`` between layers, none after the last."""
    for w, b in layers[:-1]:
        x = act(torch.addmm(b, x, w.t()))
    w, b = layers[-1]
    return _last_layer_fp32(x, w, b, lambda b_, x_, w_: torch.addmm(b_, x_, w_.t()))


def twin_mlp(x: Tensor, layers: list[tuple[Tensor, Tensor]], act) -> Tensor:
    """The stacked critics in one pass: ``x`` is [B, in] (shared) or [N, B, in]; weights are
    [N, out, in]; returns [N, B, out]."""
    n = layers[0][0].shape[0]
    if x.dim() == 2:
        x = x.expand(n, *x.shape)
    for w, b in layers[:-1]:
        x = act(torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2)))
    w, b = layers[-1]
    return _last_layer_fp32(x, w, b,
                            lambda b_, x_, w_: torch.baddbmm(b_.unsqueeze(1), x_, w_.transpose(1, 2)))


# ---------------------------------------------------------------------- hand-derived gradients
# g * d act(p) / d p, from the activation's output h (ReLU: h > 0; tanh: 1 - h^2); autograd's
# own kernels (masked_fill_ is ~25x slower on a CPU)
_ACTIVATION_GRADS = {"relu": lambda g, h: torch.ops.aten.threshold_backward(g, h, 0.0),
                     "tanh": torch.ops.aten.tanh_backward}
MANUAL_ACTIVATIONS = tuple(_ACTIVATION_GRADS)


def _affine(x: Tensor, w: Tensor, b: Tensor) -> Tensor:
    """x W^T + b for one network ([B, in], W [out, in]) or stacked ones ([N, B, in], W [N, out, in])."""
    if x.dim() == 2:
        return torch.addmm(b, x, w.t())
    return torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))


def cast_hidden(layers, dtype: torch.dtype):
    """The layers with the hidden ones' weights in ``dtype`` and the output layer's in float32."""
    return [(w.to(dtype), b.to(dtype)) for w, b in layers[:-1]] + [layers[-1]]


def mlp_forward(x: Tensor, layers, act, dtype: torch.dtype) -> tuple[list[Tensor], Tensor]:
    """An MLP's forward keeping each layer's input for :func:`mlp_backward`: ``(inputs, out)``.
    Hidden layers run in ``dtype`` (``layers`` from :func:`cast_hidden`; bfloat16: AMX / tensor
    cores), the output layer in float32."""
    inputs = []
    x = x.to(dtype)
    for w, b in layers[:-1]:
        inputs.append(x)
        x = act(_affine(x, w, b))
    x = x.float()
    inputs.append(x)
    w, b = layers[-1]
    return inputs, _affine(x, w, b)


def mlp_backward(inputs: list[Tensor], layers, g: Tensor, act_grad, dtype: torch.dtype,
                 weight_rows: slice = slice(None), input_rows: slice | None = None):
    """Backpropagate ``g`` = d loss / d out through :func:`mlp_forward`'s MLP: the (dW, db) of each
    layer from the rows ``weight_rows`` of the batch (the others only pass gradient on), and
    d loss / d input of the rows ``input_rows`` (None: not wanted)."""
    grads = []
    for k in range(len(layers) - 1, -1, -1):
        w, x = layers[k][0], inputs[k]
        gw, xw = g[..., weight_rows, :], x[..., weight_rows, :]
        grads.append((gw.transpose(-1, -2).matmul(xw).float(), gw.sum(-2).float()))
        if k > 0:  # through this layer's input, which is the previous layer's activation
            g = act_grad(g.matmul(w).to(dtype), x.to(dtype))
        elif input_rows is not None:
            g = g[..., input_rows, :].matmul(w).float()
    return grads[::-1], g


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
        self._act_grad = _ACTIVATION_GRADS.get(activation)  # None: forward_backward unavailable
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

    # ------------------------------------------------------------------ hand-derived gradients
    def forward_backward(self, tensordict: TensorDictBase, keys=("loss_actor", "loss_qvalue",
                                                                 "loss_alpha"),
                         dtype: torch.dtype = torch.float32) -> TensorDictBase:
        """:meth:`forward`'s losses with their gradients derived by hand, without autograd: the
        gradients of the losses in ``keys`` are added to the parameters' ``.grad`` (what
        ``sum(losses[keys]).backward()`` does, to float rounding; tests/test_manual_backward.py).
        ``dtype=bfloat16`` runs the hidden layers in bf16 (output layers fp32). Why: autograd's bookkeeping costs
        as much as the small matrix products themselves (docs/performance.md).

        Batched: the actor runs once on [s'; s], the critics once on [(s, a); (s, a~)]. The
        chain rule through a~ = tanh(z) * scale_a + loc_a, z = mu + sigma * eps:
          d loss_actor / d z   = (alpha / B) 2 tanh(z) - (1/B) dQ_min/da * scale_a (1 - tanh^2 z)
          d loss_actor / d mu  = d loss_actor / d z
          d loss_actor / d sigma = d loss_actor / d z * eps - (alpha / B) / sigma
          d loss_qvalue / d Q_i = 2 (Q_i - y) / B,   d loss_alpha / d log_alpha = -mean(log pi + H)
        """
        if self._act_grad is None or self.loss_function != "l2":
            raise ValueError("forward_backward derives the gradients of relu or tanh networks and "
                             f"the l2 critic loss; this loss has loss_function="
                             f"{self.loss_function!r} and {self._act.__name__}: use forward() "
                             "and autograd")
        obs, action, next_obs, reward, terminated = self._read(tensordict)
        n, n_act = obs.shape[0], action.shape[-1]
        alpha, gamma = self._alpha, self.value_estimator.gamma
        act, act_grad = self._act, self._act_grad
        a_norm, a_params = self.actor_net()
        c_norm, c_params = _layers(self.qvalue_network_params, self._critic_norm)
        t_norm, t_params = _layers(self.target_qvalue_network_params, self._critic_norm)
        a_layers, c_layers, t_layers = (cast_hidden(p, dtype) for p in (a_params, c_params, t_params))
        with torch.no_grad():
            # the actor on [s'; s]: rows :n for the target, n: for the actor loss
            a_in, out = mlp_forward(_normalized(torch.cat([next_obs, obs]), a_norm), a_layers, act,
                                    dtype)
            loc, raw = out.chunk(2, -1)
            raw = raw + self._sp_shift
            scale_free, scale = self._scale(raw)
            eps = torch.empty_like(loc)
            eps[:n].normal_(), eps[n:].normal_()  # SACLoss' draw order: next state, then state
            tanh_z, new_action, log_prob = self._squash(loc, scale, eps)
            # target: y = r + gamma (1 - terminated) min_i [Q'_i(s', a') - alpha log pi(a'|s')]
            n_q = c_layers[0][0].shape[0]
            x_t = torch.cat([_normalized(next_obs, t_norm), new_action[:n]], -1)
            _, next_q = mlp_forward(x_t.expand(n_q, *x_t.shape), t_layers, act, dtype)
            next_v = (next_q.squeeze(-1) - alpha * log_prob[:n]).min(0)[0]
            y = reward + gamma * (~terminated).to(next_v.dtype) * next_v
            # the critics on [(s, a); (s, a~)]: rows :n for loss_qvalue, n: for loss_actor
            s_c = _normalized(obs, c_norm)
            x_c = torch.cat([torch.cat([s_c, action], -1), torch.cat([s_c, new_action[n:]], -1)])
            c_in, q_all = mlp_forward(x_c.expand(n_q, *x_c.shape), c_layers, act, dtype)
            q_all = q_all.squeeze(-1)
            q, q_new = q_all[:, :n], q_all[:, n:]
            min_q_new, argmin = q_new.min(0)
            lp = log_prob[n:]
            loss_qvalue = (q - y).pow(2).sum(0).mean()
            loss_actor = (alpha * lp - min_q_new).mean()
            # backward, critics: loss_qvalue's gradient to their weights (rows :n), loss_actor's
            # to the action a~ only (rows n:, critics held constant in the actor's loss)
            g_q = torch.cat([2.0 * (q - y) / n,
                             F.one_hot(argmin, n_q).t().to(q.dtype) / -n], 1)
            c_grads, g_x = mlp_backward(c_in, c_layers, g_q.unsqueeze(-1), act_grad, dtype,
                                        weight_rows=slice(None, n), input_rows=slice(n, None))
            g_action = g_x.sum(0)[:, -n_act:]
            # backward, actor (rows n:): through a~ = tanh(z) scale_a + loc_a and log pi
            t, e, sc = tanh_z[n:], eps[n:], scale[n:]
            res = torch.finfo(t.dtype).resolution
            inside = (t.abs() <= 1 - res).to(t.dtype)  # clamp passes no gradient at the bounds
            g_z = g_action * self._act_scale * (1 - t * t) * inside + (2.0 * alpha / n) * t
            g_scale = g_z * e - (alpha / n) / sc
            g_raw = g_scale * torch.sigmoid(raw[n:]) * (scale_free[n:] >= self.scale_lb).to(t.dtype)
            a_grads, _ = mlp_backward([x[n:] for x in a_in], a_layers,
                                      torch.cat([g_z, g_raw], -1), act_grad, dtype)
        if "loss_qvalue" in keys:
            _set_grads(c_params, c_grads)
        if "loss_actor" in keys:
            _set_grads(a_params, a_grads)
        lp = lp.detach()
        if self.target_entropy is not None:
            loss_alpha = (-self.log_alpha.detach() * (lp + self.target_entropy)).mean()
            if "loss_alpha" in keys:
                accumulate_grad(self.log_alpha,
                                -(lp + self.target_entropy).mean().reshape(self.log_alpha.shape))
        else:
            loss_alpha = torch.zeros((), device=lp.device)
        return TensorDict({"loss_actor": loss_actor, "loss_qvalue": loss_qvalue,
                           "loss_alpha": loss_alpha, "alpha": alpha,
                           "entropy": -lp.mean()}, [])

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


class FastSACExploration:
    """SAC's exploration policy read off a :class:`FastSACLoss`: a ~ pi(.|s) by
    :meth:`FastSACLoss.policy`, the actor module's sample for the same noise (the same draws,
    the action to float rounding), without the actor's TensorDict modules and distribution
    object (docs/performance_log.md, fourteenth session). A callable on a TensorDict for the
    trainer's direct stepping, which samples in RANDOM exploration mode; it always samples."""

    def __init__(self, loss: FastSACLoss):
        self.loss = loss

    @torch.no_grad()
    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        obs = td.get(self.loss.obs_key)
        # the action alone: log pi, half of the policy's small ops, is not needed to act
        loc, scale = self.loss.gaussian(obs.reshape(-1, obs.shape[-1]))
        action = self.loss._action(torch.tanh(loc + scale * torch.empty_like(loc).normal_()))
        return td.set(self.loss.tensor_keys.action, action.reshape(*obs.shape[:-1], -1))


def _set_grads(layers, grads) -> None:
    for (w, b), (dw, db) in zip(layers, grads):
        accumulate_grad(w, dw)
        accumulate_grad(b, db)


__all__ = ["FastSACLoss", "FastSACExploration"]
