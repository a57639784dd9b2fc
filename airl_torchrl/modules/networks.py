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
