"""Off-policy AIRL's discriminator loss (thesis 3.2) and its generator rewards (3.2.3).

    logit D(s, a, s') = f(s, a, s') - log pi(a|s)                          (eq. 3.1)
    L = -E_E[log D] - E_pi[log(1 - D)] + L_gp    (expert 1, policy 0; eq. 3.4 corrected)

log pi is the current generator's tanh-squashed Gaussian log-density, tanh correction included
(TorchRL's ``TanhNormal.log_prob``, or ``policy_log_prob``: e.g. ``FastSACLoss.log_prob``, the
same density in closed form, cheaper; docs/concepts/performance.md); actions are clamped slightly inside the
bounds first, since expert actions on the bound have log pi = +inf under a tanh policy.

``behaviour_log_prob=True`` (not in the thesis) scores the *policy* half with the log-density
its collecting policy gave each action, read from the batch (``tensor_keys.log_prob``, the
``"action_log_prob"`` a ``ProbabilisticActor(return_log_prob=True)`` writes), in place of the
current pi's: a replay buffer is a mixture of past policies, and once the current pi is
narrow it gives their actions log pi -> -inf, hence a large logit whatever f is. The expert
half, the policy half's absorbing states (whose action D masks to 0) and the generator reward
keep the current pi.

Generator reward (section 3.2.3), chosen by ``generator_reward``:
    "airl":       log D - log(1 - D) = f - log pi                          (eq. 3.5-3.7)
    "reward_net": r_psi = g(s) or g(s, a)
Implementations 1-4 of the thesis are (reward_input, generator_reward) =
1: ("state_action", "airl"), 2: ("state", "airl"), 3: ("state_action", "reward_net"),
4: ("state", "reward_net") (the default, which worked best in the thesis).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.modules import ProbabilisticActor

from airl_torchrl.modules.discriminators import AIRLDiscriminator
from airl_torchrl.objectives.adversarial import AdversarialLoss, _tup
from airl_torchrl.transforms.absorbing import absorbing_indicator

GENERATOR_REWARDS = ("airl", "reward_net")
IMPLEMENTATIONS = {1: ("state_action", "airl"), 2: ("state", "airl"),
                   3: ("state_action", "reward_net"), 4: ("state", "reward_net")}


def _action_bounds(actor, low, high) -> tuple[torch.Tensor, torch.Tensor]:
    """The bounds actions are clamped inside: the actor's action spec by default; given ones
    must agree with it (a tanh policy scores actions on its own bounds)."""
    spec = getattr(actor, "spec", None)
    if spec is not None and "action" in getattr(spec, "keys", lambda: ())():
        spec = spec["action"]
    space = getattr(spec, "space", None)
    spec_bounds = (None if getattr(space, "low", None) is None
                   else (space.low.float().cpu(), space.high.float().cpu()))
    if low is None and high is None:
        if spec_bounds is None:
            raise ValueError("AIRLLoss: the actor has no bounded action spec; pass action_low "
                             "and action_high")
        return spec_bounds
    if low is None or high is None:
        raise ValueError("AIRLLoss: pass both action_low and action_high, or neither (the "
                         "actor's action spec)")
    low, high = (torch.as_tensor(b, dtype=torch.float32).cpu() for b in (low, high))
    if spec_bounds is not None and not (
            torch.allclose(torch.broadcast_to(low, spec_bounds[0].shape), spec_bounds[0])
            and torch.allclose(torch.broadcast_to(high, spec_bounds[1].shape), spec_bounds[1])):
        raise ValueError(f"AIRLLoss: action bounds [{low.tolist()}, {high.tolist()}] differ from "
                         f"the actor's [{spec_bounds[0].tolist()}, {spec_bounds[1].tolist()}]")
    return low, high


class AIRLLoss(AdversarialLoss):
    @dataclass
    class _AcceptedKeys(AdversarialLoss._AcceptedKeys):
        log_prob: NestedKey = "action_log_prob"  # the behaviour policy's (behaviour_log_prob)

    default_keys = _AcceptedKeys

    def __init__(self, discriminator: AIRLDiscriminator, actor: ProbabilisticActor, *,
                 generator_reward: str = "reward_net", gp_weight: float = 10.0,
                 gp_center: float = 1.0, behaviour_log_prob: bool = False,
                 action_low: torch.Tensor | float | None = None,
                 action_high: torch.Tensor | float | None = None,
                 action_clamp_eps: float = 1e-4,
                 policy_log_prob: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None):
        super().__init__(discriminator, gp_weight=gp_weight, gp_center=gp_center)
        if generator_reward not in GENERATOR_REWARDS:
            raise ValueError(f"generator_reward must be one of {GENERATOR_REWARDS}, "
                             f"got {generator_reward!r}")
        self.generator_reward = generator_reward
        self.behaviour_log_prob = bool(behaviour_log_prob)
        # the generator is trained elsewhere (SACLoss); it is only read here
        self.__dict__["actor"] = actor
        self.__dict__["policy_log_prob"] = policy_log_prob  # (obs, act) -> log pi, shape batch
        low, high = _action_bounds(actor, action_low, action_high)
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

    @property
    def in_keys(self) -> list:
        keys = super().in_keys
        k = self.tensor_keys
        return keys + [(k.policy, *_tup(k.log_prob))] if self.behaviour_log_prob else keys

    def _log_pi_both(self, both, n_expert: int, policy: TensorDictBase):
        if not self.behaviour_log_prob:
            return super()._log_pi_both(both, n_expert, policy)
        # the expert half under the current pi, the policy half under its collecting policy
        behaviour = self._entry(policy, "log_prob").reshape(-1, 1).to(both[0].dtype)
        if behaviour.shape[0] != both[0].shape[0] - n_expert:
            raise ValueError(f"AIRLLoss: the policy half's {self.tensor_keys.log_prob} must "
                             f"have one entry per transition, got shape "
                             f"{tuple(self._entry(policy, 'log_prob').shape)}")
        obs_p, act_p = both[0][n_expert:], both[1][n_expert:]
        if self.discriminator.absorbing:  # D reads (s_a, 0) at an absorbing state, whichever
            # half it is in: score it as the expert half is scored, under the current pi
            # (log pi of the whole half and a where: no data-dependent shapes for compile;
            # eager skips it for a half without absorbing rows, e.g. any env without terminals)
            absorbing = absorbing_indicator(obs_p)
            if torch.compiler.is_compiling() or absorbing.any():
                behaviour = torch.where(absorbing, self.log_pi(obs_p, act_p), behaviour)
        return torch.cat([self.log_pi(both[0][:n_expert], both[1][:n_expert]), behaviour])

    @torch.no_grad()
    def reward(self, transitions: TensorDictBase) -> torch.Tensor:
        """The generator's reward for a batch of transitions (for ``LearnedReward``)."""
        # r_psi reads (s, a) only; f - log pi reads s' and the terminal flag too
        inputs, terminated = self._unpack(transitions, score=self.generator_reward == "airl")
        if self.generator_reward == "reward_net":
            return self.discriminator.g(*inputs[:2])
        return self._logits(inputs, terminated)  # log D - log(1 - D)
