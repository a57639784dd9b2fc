"""Multiplicative Compositional Policy actor (thesis 5.1-5.2; Peng et al. 2019).

k Gaussian primitives N(mu_i(s), sigma_i(s)) on a shared trunk, and a gating network with
softmax weights w_i(s), composed multiplicatively (a product of Gaussians), per action
dimension j:

    "precision" (default, the MCP paper):
        sigma_j = (sum_i w_i / sigma_ij^2)^(-1/2),   mu_j = sigma_j^2 * sum_i w_i mu_ij / sigma_ij^2
    "thesis" (the thesis' code and eq. 5.3-5.4 read with sigma as the standard deviation):
        sigma_j = (sum_i w_i / sigma_ij)^(-1),       mu_j = sigma_j * sum_i w_i mu_ij / sigma_ij

The composite Gaussian is then tanh-squashed (TorchRL ``TanhNormal``), so the actor plugs into
TorchRL's ``SACLoss`` like any SAC actor. :func:`set_mcp_trainable` selects what transfer
trains: the gating network only (primitives frozen) or everything; :func:`reset_gating`
re-initialises the gating network.
"""
from __future__ import annotations

from typing import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torch.nn import functional as F
from torchrl.data import TensorSpec
from torchrl.envs.utils import ExplorationType
from torchrl.modules import ProbabilisticActor
from torchrl.modules.distributions import TanhNormal

from airl_torchrl.modules.networks import make_mlp, with_obs_norm

COMPOSITIONS = ("precision", "thesis")


def compose_primitives(w: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor,
                       composition: str = "precision") -> tuple[torch.Tensor, torch.Tensor]:
    """Compose primitives. ``w``: [..., k]; ``mu``, ``sigma``: [..., k, A]. Returns mean and
    standard deviation of shape [..., A]."""
    w = w.unsqueeze(-1)
    if composition == "precision":
        precision = (w / sigma.pow(2)).sum(-2)
        std = precision.rsqrt()
        return std.pow(2) * (w * mu / sigma.pow(2)).sum(-2), std
    if composition == "thesis":
        inv = (w / sigma).sum(-2)
        std = 1.0 / inv
        return std * (w * mu / sigma).sum(-2), std
    raise ValueError(f"composition must be one of {COMPOSITIONS}, got {composition!r}")


class MCPNet(nn.Module):
    """obs -> (loc, scale) of the composite Gaussian (before the tanh)."""

    def __init__(self, obs_dim: int, act_dim: int, num_primitives: int = 8,
                 trunk: Sequence[int] = (256, 256), gating: Sequence[int] = (256, 256),
                 composition: str = "precision", scale_lb: float = 1e-4):
        super().__init__()
        if int(num_primitives) < 1:
            raise ValueError(f"the MCP actor needs k >= 1 primitives, got k={num_primitives}")
        if composition not in COMPOSITIONS:
            raise ValueError(f"composition must be one of {COMPOSITIONS}, got {composition!r}")
        self.k, self.act_dim, self.composition, self.scale_lb = int(num_primitives), act_dim, composition, scale_lb
        self.trunk = make_mlp(obs_dim, trunk[-1], trunk[:-1], "relu")
        self.primitives = nn.Linear(trunk[-1], self.k * 2 * act_dim)  # k heads of (mu, sigma)
        self.gating = make_mlp(obs_dim, self.k, gating, "relu")

    def weights(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.softmax(self.gating(obs), -1)

    def primitive_params(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.primitives(F.relu(self.trunk(obs)))
        out = out.view(*obs.shape[:-1], self.k, 2, self.act_dim)
        return out[..., 0, :], F.softplus(out[..., 1, :]) + self.scale_lb

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, sigma = self.primitive_params(obs)
        return compose_primitives(self.weights(obs), mu, sigma, self.composition)


def make_mcp_actor(observation_spec: TensorSpec, action_spec: TensorSpec, num_primitives: int = 8,
                   trunk: Sequence[int] = (256, 256), gating: Sequence[int] = (256, 256),
                   composition: str = "precision", obs_key: str = "observation",
                   obs_norm: nn.Module | None = None) -> ProbabilisticActor:
    """A SAC-compatible actor whose Gaussian is an MCP composition, tanh-squashed
    (``obs_norm``: an :class:`~airl_torchrl.modules.networks.ObsNorm` of its input)."""
    net = MCPNet(observation_spec.shape[-1], action_spec.shape[-1], num_primitives, trunk, gating,
                 composition)
    net = with_obs_norm(net, obs_norm)
    module = TensorDictModule(net, in_keys=[obs_key], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module, in_keys=["loc", "scale"], spec=action_spec, distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high,
                             "tanh_loc": False},
        default_interaction_type=ExplorationType.RANDOM, return_log_prob=False)


def mcp_net(actor: nn.Module) -> MCPNet:
    nets = [m for m in actor.modules() if isinstance(m, MCPNet)]
    if not nets:
        raise ValueError("not an MCP actor (no MCPNet inside)")
    return nets[0]


TRAIN_MODES = ("all", "gating")


def set_mcp_trainable(actor: nn.Module, mode: str) -> None:
    """``"gating"``: only the gating network learns (trunk and primitives frozen); ``"all"``."""
    if mode not in TRAIN_MODES:
        raise ValueError(f"MCP train mode must be one of {TRAIN_MODES}, got {mode!r}")
    net = mcp_net(actor)
    for p in list(net.trunk.parameters()) + list(net.primitives.parameters()):
        p.requires_grad_(mode == "all")
    for p in net.gating.parameters():
        p.requires_grad_(True)


def reset_gating(actor: nn.Module) -> None:
    """Re-initialise the gating network (transfer without the prior gating function)."""
    for m in mcp_net(actor).gating.modules():
        if isinstance(m, nn.Linear):
            m.reset_parameters()
