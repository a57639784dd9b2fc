"""The one network builder of the project: MLPs, SAC's tanh-Gaussian actor, deterministic actors
and Q/V critics as TensorDictModules."""
from __future__ import annotations

from typing import Sequence

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import TensorSpec
from torchrl.envs.utils import ExplorationType
from torchrl.modules import MLP, AdditiveGaussianModule, ProbabilisticActor, TanhModule, ValueOperator
from torchrl.modules.distributions import TanhNormal

from airl_torchrl.transforms.absorbing import absorbing_indicator

ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU, "leaky_relu": nn.LeakyReLU}


def layer_widths(name: str, hidden) -> tuple[int, ...]:
    """``hidden`` (a config's list of hidden-layer widths) as a tuple of positive ints, or an
    error that names the option ``name``."""
    try:
        if isinstance(hidden, (int, str)):
            raise TypeError
        widths = tuple(int(h) for h in hidden)
    except (TypeError, ValueError):
        widths = None
    if widths is None or any(w < 1 for w in widths):
        raise ValueError(f"{name} must be a list of hidden-layer widths (positive integers), "
                         f"e.g. {name}=[256,256]; got {hidden!r}")
    return widths


def make_mlp(in_features: int | None, out_features: int, hidden: Sequence[int],
             activation: str = "relu", device: torch.device | str = "cpu") -> MLP:
    """An MLP ``in -> hidden... -> out`` with ``activation`` between layers (none after the last).
    ``in_features=None`` infers the input size lazily."""
    if activation not in ACTIVATIONS:
        raise ValueError(f"unknown activation {activation!r}; choose from {sorted(ACTIVATIONS)}")
    return MLP(in_features=in_features, out_features=out_features, num_cells=list(hidden),
               activation_class=ACTIVATIONS[activation], device=device)


def has_closed_form_input_grad(mlp: nn.Module) -> bool:
    """Whether :func:`mlp_with_input_grad` handles ``mlp``: Linear layers with Tanh or ReLU
    between them and one output."""
    layers = list(mlp) if isinstance(mlp, nn.Sequential) else []
    return (bool(layers) and isinstance(layers[-1], nn.Linear) and layers[-1].out_features == 1
            and all(isinstance(m, (nn.Linear, nn.Tanh, nn.ReLU)) for m in layers))


def mlp_with_input_grad(mlp: nn.Sequential, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``y = mlp(x)`` (shape ``batch + (1,)``) and ``dy/dx`` (shape of ``x``) per sample, with the
    chain rule written out: dy/dx = W_1^T (sigma'_1 * W_2^T (... sigma'_L * w_out)). Both are
    ordinary differentiable functions of the weights, so a gradient penalty built on ``dy/dx``
    needs one backward, not a double backward (which torch.compile cannot trace)."""
    linears, slopes, h = [], [], x
    for layer in mlp:
        if isinstance(layer, nn.Linear):
            linears.append(layer)
            h = layer(h)
        elif isinstance(layer, nn.Tanh):
            h = torch.tanh(h)
            slopes.append(1 - h * h)
        elif isinstance(layer, nn.ReLU):
            slopes.append((h > 0).to(h.dtype))
            h = torch.relu(h)
        else:
            raise TypeError(f"no closed-form input gradient for {type(layer).__name__} "
                            "(has_closed_form_input_grad says which MLPs are handled)")
    grad = linears[-1].weight.expand(*x.shape[:-1], -1)  # d y / d (last hidden layer)
    for layer, slope in zip(reversed(linears[:-1]), reversed(slopes)):
        grad = (grad * slope) @ layer.weight
    return h, grad



def tanh_by_sigmoid(x: torch.Tensor) -> torch.Tensor:
    """tanh(x) = 2 sigmoid(2x) - 1, within 2e-7 of ``torch.tanh``. Why: ``torch.tanh`` is slow on
    some CPUs, eagerly and in inductor's kernels alike (an AMD EPYC with AVX-512: 371 against
    151 us eagerly, 324 against 162 compiled, on D's [1536, 100]; docs/performance_log.md,
    fifteenth session)."""
    return 2 * torch.sigmoid(2 * x) - 1


# the tanh of the written-out discriminator pass (MLPPenaltyGrads)
PENALTY_TANH = tanh_by_sigmoid


class MLPPenaltyGrads:
    """The parameter gradients of ``sum_b a_b y_b + sum_b v_b . dy_b/dx_b`` for a Tanh / ReLU MLP
    ``y = mlp(x)`` with one output, written out (no autograd): what a discriminator loss built
    on the scores (cotangent ``a``) and on their input gradients (a gradient penalty; cotangent
    ``v``) needs, without a double backward.

    ``__init__`` runs the forward on all rows of ``x`` (:attr:`y`) and the input gradient on its
    last ``n_penalty`` rows (:attr:`input_grad`, as :func:`mlp_with_input_grad`), the penalty's
    points; :meth:`backward` takes ``a`` [B, 1] and ``v`` [n_penalty, in] and sets ``.grad`` of
    the MLP's parameters. With layers p_k = W_k h_{k-1} + b_k, h_k = act(p_k), d_k = act'(p_k),
    rho_k = d y / d p_k, the penalty's part is the gradient of the directional derivative
    S = v . dy/dx, whose forward tangents are t_0 = v, q_k = W_k t_{k-1}, t_k = d_k q_k:
        dS/dW_k = pbar_k^T h_{k-1} + rho_k^T t_{k-1},  pbar_k = d_k hbar_k + act''(p_k) tbar_k q_k,
    with tbar_k = W_{k+1}^T rho_{k+1} and hbar_k the back-propagated a and pbar (the usual chain).
    act'' = -2 h d for tanh, 0 for ReLU."""

    def __init__(self, mlp: nn.Sequential, x: torch.Tensor, n_penalty: int):
        if not has_closed_form_input_grad(mlp):
            raise TypeError("MLPPenaltyGrads handles Linear layers with Tanh or ReLU between "
                            "them and one output")
        acts = {type(m) for m in mlp if not isinstance(m, nn.Linear)}
        if len(acts) > 1:
            raise TypeError("MLPPenaltyGrads needs one activation throughout")
        self.linears = [m for m in mlp if isinstance(m, nn.Linear)]
        self.tanh, self.n_penalty = nn.Tanh in acts, int(n_penalty)
        self.hs, self.ds = [x], []
        h = x
        for lin in self.linears[:-1]:
            p = torch.addmm(lin.bias, h, lin.weight.t())
            if self.tanh:
                h = PENALTY_TANH(p)
                self.ds.append(1 - h * h)
            else:
                h = torch.relu(p)
                self.ds.append((p > 0).to(p.dtype))
            self.hs.append(h)
        last = self.linears[-1]
        self.y = torch.addmm(last.bias, h, last.weight.t())
        # reverse chain on the penalty's rows: tbar_k = W_{k+1}^T rho_{k+1} (last: w_out)
        rows = slice(x.shape[0] - self.n_penalty, None)
        self.tbars, self.rhos = [], []
        tbar = last.weight.expand(self.n_penalty, -1)
        for k in range(len(self.ds) - 1, -1, -1):
            rho = tbar * self.ds[k][rows]
            self.tbars.insert(0, tbar)
            self.rhos.insert(0, rho)
            tbar = rho @ self.linears[k].weight
        self.input_grad = tbar

    def backward(self, a: torch.Tensor, v: torch.Tensor) -> None:
        rows = slice(self.hs[0].shape[0] - self.n_penalty, None)
        t, ts, qs = v, [v], []  # forward tangents on the penalty's rows
        for lin, d in zip(self.linears[:-1], self.ds):
            q = t @ lin.weight.t()
            t = q * d[rows]
            qs.append(q)
            ts.append(t)
        last = self.linears[-1]
        accumulate_grad(last.weight, torch.addmm(ts[-1].sum(0, keepdim=True), a.t(), self.hs[-1]))
        accumulate_grad(last.bias, a.sum(0))
        hbar = a * last.weight  # [B, 1] x [1, H]
        for k in range(len(self.ds) - 1, -1, -1):
            pbar = self.ds[k] * hbar
            if self.tanh:  # act'' = -2 h d: through d_k in t_k = d_k q_k
                pbar[rows] -= 2 * self.hs[k + 1][rows] * self.ds[k][rows] * self.tbars[k] * qs[k]
            lin = self.linears[k]
            accumulate_grad(lin.weight, torch.addmm(pbar.t() @ self.hs[k], self.rhos[k].t(), ts[k]))
            accumulate_grad(lin.bias, pbar.sum(0))
            if k > 0:
                hbar = pbar @ lin.weight


def accumulate_grad(param: torch.Tensor, grad: torch.Tensor) -> None:
    """Add ``grad`` to ``param.grad``, as ``backward()`` does (written-out gradients)."""
    param.grad = grad if param.grad is None else param.grad + grad


def _features(spec: TensorSpec) -> int:
    return int(spec.shape[-1])


def normalize_obs(obs: torch.Tensor, loc: torch.Tensor, scale: torch.Tensor,
                  absorbing: bool = False) -> torch.Tensor:
    """(s - loc) / scale; with ``absorbing`` the absorbing state (0, ..., 0, 1) passes unchanged
    (-loc / scale would put it far from every real state)."""
    normed = (obs - loc) / scale
    if not absorbing:
        return normed
    return torch.where(absorbing_indicator(obs), obs, normed)


class ObsNorm(nn.Module):
    """Fixed input normalisation of a network's observation (buffers: saved with the weights).
    Why: on the mazes positions span 0.6 and the goal region 0.03; raw inputs leave the agent too
    little resolution there (docs/results_ch3.md, "Normalised agent inputs")."""

    def __init__(self, loc: Sequence[float], scale: Sequence[float], absorbing: bool = False):
        super().__init__()
        self.register_buffer("loc", torch.as_tensor(loc, dtype=torch.float32).clone())
        self.register_buffer("scale", torch.as_tensor(scale, dtype=torch.float32).clone())
        self.absorbing = absorbing

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return normalize_obs(obs, self.loc, self.scale, self.absorbing)


class NormalizedInput(nn.Module):
    """``net(norm(obs), *rest)``: the observation normalised, other inputs (the action) as given."""

    def __init__(self, norm: ObsNorm, net: nn.Module):
        super().__init__()
        self.norm, self.net = norm, net

    def forward(self, obs: torch.Tensor, *rest: torch.Tensor) -> torch.Tensor:
        return self.net(self.norm(obs), *rest)


def with_obs_norm(net: nn.Module, obs_norm: ObsNorm | None) -> nn.Module:
    """``net`` reading the normalised observation (``net`` itself when ``obs_norm`` is None)."""
    return net if obs_norm is None else NormalizedInput(obs_norm, net)


def find_obs_norm(module: nn.Module) -> ObsNorm | None:
    """The :class:`ObsNorm` of an actor or critic built here (None when it reads raw inputs)."""
    return next((m for m in module.modules() if isinstance(m, ObsNorm)), None)


def make_tanh_gaussian_actor(observation_spec: TensorSpec, action_spec: TensorSpec,
                             hidden: Sequence[int] = (256, 256), activation: str = "relu",
                             obs_key: str = "observation", scale_lb: float = 1e-4,
                             device: torch.device | str = "cpu",
                             obs_norm: ObsNorm | None = None) -> ProbabilisticActor:
    """SAC's actor: a = tanh-squashed N(mu(s), sigma(s)) rescaled to the action bounds.
    ``log_prob`` of the resulting ``TanhNormal`` includes the tanh correction. ``obs_norm``:
    the MLP reads the normalised observation."""
    n_act = _features(action_spec)
    net = nn.Sequential(
        with_obs_norm(make_mlp(_features(observation_spec), 2 * n_act, hidden, activation,
                               device), obs_norm),
        NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=scale_lb),
    )
    module = TensorDictModule(net, in_keys=[obs_key], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high,
                             "tanh_loc": False},
        default_interaction_type=ExplorationType.RANDOM,
        return_log_prob=False,
    )


def make_deterministic_actor(observation_spec: TensorSpec, action_spec: TensorSpec,
                             hidden: Sequence[int] = (400, 300), activation: str = "relu",
                             obs_key: str = "observation",
                             device: torch.device | str = "cpu",
                             obs_norm: ObsNorm | None = None) -> TensorDictSequential:
    """TD3/DDPG's actor: a = tanh(net(s)) rescaled to the action bounds."""
    net = TensorDictModule(with_obs_norm(make_mlp(_features(observation_spec),
                                                  _features(action_spec), hidden, activation,
                                                  device), obs_norm),
                           in_keys=[obs_key], out_keys=["param"])
    return TensorDictSequential(
        net, TanhModule(in_keys=["param"], out_keys=["action"], spec=action_spec))


def make_gaussian_exploration(actor: TensorDictSequential, action_spec: TensorSpec,
                              sigma: float = 0.1) -> TensorDictSequential:
    """Constant Gaussian exploration noise N(0, sigma) on the action (TD3 paper), clipped to the
    bounds. The noise is only added under ExplorationType.RANDOM (training rollouts)."""
    max_action = float(action_spec.space.high.abs().max())
    noise = AdditiveGaussianModule(spec=action_spec, sigma_init=sigma * max_action,
                                   sigma_end=sigma * max_action, annealing_num_steps=1,
                                   device=action_spec.device)  # drawn where the action is
    return TensorDictSequential(actor, noise)


def make_qvalue(observation_spec: TensorSpec, action_spec: TensorSpec,
                hidden: Sequence[int] = (256, 256), activation: str = "relu",
                obs_key: str = "observation", out_key: str = "state_action_value",
                device: torch.device | str = "cpu",
                obs_norm: ObsNorm | None = None) -> ValueOperator:
    """Q(s, a): an MLP on the concatenation [s, a] (``obs_norm``: s normalised)."""
    in_features = _features(observation_spec) + _features(action_spec)
    return ValueOperator(with_obs_norm(make_mlp(in_features, 1, hidden, activation, device),
                                       obs_norm),
                         in_keys=[obs_key, "action"], out_keys=[out_key])


def make_state_value(observation_spec: TensorSpec, hidden: Sequence[int] = (256, 256),
                     activation: str = "relu", obs_key: str = "observation",
                     out_key: str = "state_value",
                     device: torch.device | str = "cpu") -> ValueOperator:
    """V(s): an MLP on the state."""
    return ValueOperator(make_mlp(_features(observation_spec), 1, hidden, activation, device),
                         in_keys=[obs_key], out_keys=[out_key])
