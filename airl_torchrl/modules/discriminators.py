"""Discriminators of DAC and off-policy AIRL (thesis 3.1-3.2), in the thesis' symbols.

AIRL (eq. 3.1-3.3):  f(s, a, s') = g(s[, a]) + gamma * (1 - terminated) * h(s') - h(s)
                     D = exp(f) / (exp(f) + pi(a|s)),  so  logit D = f - log pi(a|s)
with g = r_psi the reward network and h = V_omega the shaping network. Terminal (not truncated)
transitions do not bootstrap h(s'); with absorbing states nothing is terminal and h(s_a) is
learned. gamma must be the generator's gamma.

DAC: logit D(s, a) = MLP([s, a]) with 2 x 100 tanh units (thesis 3.3.2).

Both expose ``inputs(obs, act, next_obs)`` (the tensors a gradient penalty interpolates) and
``score(*inputs, terminated)`` (the trainable part of the logit: DAC's MLP output, AIRL's f);
the logit itself (score - log pi for AIRL) is the loss' (:mod:`airl_torchrl.objectives`). With ``absorbing=True`` the action of an absorbing state (last observation entry 1) is masked
to zero, for expert and policy data alike.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from airl_torchrl.modules.networks import make_mlp, normalize_obs
from airl_torchrl.transforms.absorbing import absorbing_indicator

REWARD_INPUTS = ("state", "state_action")


def mask_absorbing_action(obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
    return act * (~absorbing_indicator(obs)).to(act.dtype)


class DACDiscriminator(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (100, 100),
                 activation: str = "tanh", absorbing: bool = False):
        super().__init__()
        self.obs_dim, self.act_dim, self.absorbing = obs_dim, act_dim, absorbing
        self.net = make_mlp(obs_dim + act_dim, 1, hidden, activation)

    def inputs(self, obs, act, next_obs=None) -> tuple[torch.Tensor, ...]:
        return (obs, mask_absorbing_action(obs, act) if self.absorbing else act)

    def score(self, obs, act, terminated=None) -> torch.Tensor:
        return self.net(torch.cat([obs, act], -1))


class AIRLDiscriminator(nn.Module):
    """``normalize_obs=True``: g and h read (s - loc) / scale, with loc and scale buffers (set by
    :meth:`set_obs_normalization`, e.g. from the expert's states; saved with the weights), and
    :meth:`input_scales` lets the gradient penalty act on normalised inputs. Why: the penalty
    holds ||grad f|| near 1 in input units, so in a state space of size 0.6 (the mazes) f cannot
    vary by more than ~0.6 and r_psi is nearly flat around the goal."""

    def __init__(self, obs_dim: int, act_dim: int, gamma: float, reward_input: str = "state",
                 hidden: Sequence[int] = (100, 100), activation: str = "tanh",
                 absorbing: bool = False, normalize_obs: bool = False):
        super().__init__()
        if reward_input not in REWARD_INPUTS:
            raise ValueError(f"reward_input must be one of {REWARD_INPUTS}, got {reward_input!r}")
        if not 0 <= gamma < 1:
            raise ValueError(f"gamma must be in [0, 1), got {gamma}")
        self.obs_dim, self.act_dim, self.gamma = obs_dim, act_dim, float(gamma)
        self.reward_input, self.absorbing = reward_input, absorbing
        g_in = obs_dim + (act_dim if reward_input == "state_action" else 0)
        self.g_net = make_mlp(g_in, 1, hidden, activation)  # r_psi
        self.h_net = make_mlp(obs_dim, 1, hidden, activation)  # V_omega
        self.normalize_obs = normalize_obs
        if normalize_obs:  # buffers only then: checkpoints of unnormalised runs stay loadable
            self.register_buffer("obs_loc", torch.zeros(obs_dim))
            self.register_buffer("obs_scale", torch.ones(obs_dim))

    def set_obs_normalization(self, loc: torch.Tensor, scale: torch.Tensor) -> None:
        if not self.normalize_obs:
            raise ValueError("this discriminator was built with normalize_obs=False")
        if loc.shape != self.obs_loc.shape or scale.shape != self.obs_scale.shape or not (scale > 0).all():
            raise ValueError(f"normalisation needs loc and positive scale of shape "
                             f"{tuple(self.obs_loc.shape)}, got {tuple(loc.shape)}, {tuple(scale.shape)}")
        self.obs_loc.copy_(loc)
        self.obs_scale.copy_(scale)

    def _norm(self, obs: torch.Tensor) -> torch.Tensor:
        if not self.normalize_obs:
            return obs
        # the absorbing state stays (0, ..., 0, 1): -loc/scale would put it far off (Hopper: -25)
        return normalize_obs(obs, self.obs_loc, self.obs_scale, self.absorbing)

    def input_scales(self, obs, act, next_obs) -> tuple[torch.Tensor | float, ...]:
        """Per-entry scale of each of :meth:`inputs`: d f / d(normalised x) = scale * d f / dx
        (1 for absorbing states, which are not normalised)."""
        if not self.normalize_obs:
            return (1.0, 1.0, 1.0)
        def scale(o):
            return (torch.where(absorbing_indicator(o), torch.ones_like(o), self.obs_scale.expand_as(o))
                    if self.absorbing else self.obs_scale)
        return (scale(obs), 1.0, scale(next_obs))

    def inputs(self, obs, act, next_obs) -> tuple[torch.Tensor, ...]:
        return (obs, mask_absorbing_action(obs, act) if self.absorbing else act, next_obs)

    def g(self, obs: torch.Tensor, act: torch.Tensor | None = None) -> torch.Tensor:
        """r_psi(s) or r_psi(s, a)."""
        if self.reward_input == "state_action":
            return self.g_net(torch.cat([self._norm(obs), act], -1))
        return self.g_net(self._norm(obs))

    def h(self, obs: torch.Tensor) -> torch.Tensor:
        """V_omega(s)."""
        return self.h_net(self._norm(obs))

    def score(self, obs, act, next_obs, terminated) -> torch.Tensor:
        """f(s, a, s') = g + gamma (1 - terminated) h(s') - h(s)   (eq. 3.2-3.3)."""
        not_terminal = 1.0 - terminated.to(obs.dtype)
        h_s, h_next = self.h(torch.stack([obs, next_obs])).unbind(0)  # one V_omega pass for both
        return self.g(obs, act) + self.gamma * not_terminal * h_next - h_s

    def f(self, obs, act, next_obs, terminated) -> torch.Tensor:
        """f of raw transitions: :meth:`score` of :meth:`inputs` (absorbing actions masked)."""
        return self.score(*self.inputs(obs, act, next_obs), terminated)
