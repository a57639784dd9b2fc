"""Off-policy AIRL's discriminator loss (thesis 3.2) and its generator rewards (3.2.3).

    logit D(s, a, s') = f(s, a, s') - log pi(a|s)                          (eq. 3.1)
    L = -E_E[log D] - E_pi[log(1 - D)] + L_gp    (expert 1, policy 0; eq. 3.4 corrected)

log pi is the current generator's tanh-squashed Gaussian log-density, tanh correction included
(TorchRL's ``TanhNormal.log_prob``, or ``policy_log_prob``: e.g. ``FastSACLoss.log_prob``, the
same density in closed form, cheaper; docs/performance.md); actions are clamped slightly inside the
bounds first, since expert actions on the bound have log pi = +inf under a tanh policy.

Generator reward (section 3.2.3), chosen by ``generator_reward``:
    "airl":       log D - log(1 - D) = f - log pi                          (eq. 3.5-3.7)
    "reward_net": r_psi = g(s) or g(s, a)
Implementations 1-4 of the thesis are (reward_input, generator_reward) =
1: ("state_action", "airl"), 2: ("state", "airl"), 3: ("state_action", "reward_net"),
4: ("state", "reward_net") (the default, which worked best in the thesis).
"""
from __future__ import annotations

from typing import Callable

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.modules import ProbabilisticActor

from airl_torchrl.modules.discriminators import AIRLDiscriminator
from airl_torchrl.objectives.adversarial import AdversarialLoss

GENERATOR_REWARDS = ("airl", "reward_net")
IMPLEMENTATIONS = {1: ("state_action", "airl"), 2: ("state", "airl"),
                   3: ("state_action", "reward_net"), 4: ("state", "reward_net")}


class AIRLLoss(AdversarialLoss):
    def __init__(self, discriminator: AIRLDiscriminator, actor: ProbabilisticActor, *,
                 generator_reward: str = "reward_net", gp_weight: float = 10.0,
                 action_low: torch.Tensor | float = -1.0, action_high: torch.Tensor | float = 1.0,
                 action_clamp_eps: float = 1e-4,
                 policy_log_prob: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
                 closed_form_gp: bool = True):
        super().__init__(discriminator, gp_weight=gp_weight, closed_form_gp=closed_form_gp)
        if generator_reward not in GENERATOR_REWARDS:
            raise ValueError(f"generator_reward must be one of {GENERATOR_REWARDS}, "
                             f"got {generator_reward!r}")
        self.generator_reward = generator_reward
        # the generator is trained elsewhere (SACLoss); it is only read here
        self.__dict__["actor"] = actor
        self.__dict__["policy_log_prob"] = policy_log_prob  # (obs, act) -> log pi, shape batch
        low, high = torch.as_tensor(action_low, dtype=torch.float32), torch.as_tensor(action_high, dtype=torch.float32)
        margin = action_clamp_eps * (high - low)
        self.register_buffer("action_min", low + margin)
        self.register_buffer("action_max", high - margin)

    @torch.no_grad()
    def log_pi(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """log pi(a|s) of the current generator, shape ``batch + (1,)``."""
        act = torch.clamp(act, self.action_min, self.action_max)
        if self.policy_log_prob is not None:
            return self.policy_log_prob(obs, act).unsqueeze(-1)
        obs_key = self.actor.in_keys[0]
        dist = self.actor.get_dist(TensorDict({obs_key: obs}, obs.shape[:-1]))
        return dist.log_prob(act).unsqueeze(-1)

    @torch.no_grad()
    def reward(self, transitions: TensorDictBase) -> torch.Tensor:
        """The generator's reward for a batch of transitions (for ``LearnedReward``)."""
        (obs, act, nobs), terminated = self._unpack(transitions)
        if self.generator_reward == "reward_net":
            return self.discriminator.g(obs, act)
        return self.discriminator.score(obs, act, nobs, terminated) - self.log_pi(obs, act)
