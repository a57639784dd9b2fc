"""The discriminator phase of off-policy AIRL and DAC: its config (the ``discriminator``
section of a recipe) and one discriminator update on a fresh expert and policy batch."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict

from airl_torchrl.guard import check_finite, check_losses_and_grads, norm_of, optimizer_params
from airl_torchrl.modules.discriminators import REWARD_INPUTS
from airl_torchrl.modules.networks import ACTIVATIONS, layer_widths
from airl_torchrl.objectives.adversarial import check_gp_center
from airl_torchrl.objectives.airl import GENERATOR_REWARDS, IMPLEMENTATIONS

METHODS = ("airl", "dac")
D_LOSSES = ("loss_discriminator", "loss_gradient_penalty")  # D's update minimises their sum


@dataclass
class DiscriminatorConfig:
    method: str = "airl"                 # airl | dac
    reward_input: str = "state"          # AIRL g = r_psi(s) | r_psi(s, a)
    generator_reward: str = "reward_net"  # AIRL: reward_net (r_psi) | airl (f - log pi)
    implementation: int | None = None    # thesis 3.2.3 preset 1-4 (overrides the two above)
    hidden: tuple[int, ...] = (100, 100)
    activation: str = "tanh"
    lr: float = 1e-3
    gp_weight: float = 10.0
    # the penalty pulls ||grad score|| to gp_center: 1 (DAC's, which the thesis follows) or 0
    # (zero-centred; not in the thesis, docs/concepts/imitation.md)
    gp_center: float = 1.0
    batch_size: int = 256
    # D's policy batch from the last policy_window transitions (None: the whole buffer, as in
    # the thesis). AIRL's logit f - log pi scores buffer actions under the *current* pi; actions
    # of long-gone policies get log pi -> -inf once pi narrows, and D can no longer classify.
    policy_window: int | None = None
    # AIRL: D's policy half scored with the log pi its collecting policy gave each action
    # (stored by the collector; warm-up actions: the uniform density), not the current pi's.
    # Not in the thesis (docs/concepts/imitation.md)
    behaviour_log_prob: bool = False
    # AIRL: g, h and the gradient penalty on states normalised by the expert's state mean/std
    normalize_obs: bool = False
    # stop training D after this many updates (None: train it throughout): the generator then
    # optimises a fixed r_psi, e.g. while its entropy target is annealed (docs/results_ch3.md)
    max_updates: int | None = None
    # torch.compile D's loss forward + backward and the generator's relabeling
    # (docs/concepts/performance.md)
    compile: bool = False

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.implementation is not None:
            if self.implementation not in IMPLEMENTATIONS:
                raise ValueError(f"implementation must be one of {sorted(IMPLEMENTATIONS)}")
            self.reward_input, self.generator_reward = IMPLEMENTATIONS[self.implementation]
        if self.reward_input not in REWARD_INPUTS:
            raise ValueError(f"reward_input must be one of {REWARD_INPUTS}, "
                             f"got {self.reward_input!r}")
        if self.generator_reward not in GENERATOR_REWARDS:
            raise ValueError(f"generator_reward must be one of "
                             f"{GENERATOR_REWARDS}, got {self.generator_reward!r}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {tuple(ACTIVATIONS)}, "
                             f"got {self.activation!r}")
        if not self.lr > 0:
            raise ValueError(f"lr must be positive, got {self.lr}")
        if self.batch_size <= 0:
            raise ValueError(f"batch_size must be positive, got {self.batch_size}")
        if self.gp_weight < 0:
            raise ValueError(f"gp_weight must be >= 0, got {self.gp_weight}")
        check_gp_center(self.gp_center)
        if self.policy_window is not None and (not isinstance(self.policy_window, int)
                                               or self.policy_window < self.batch_size):
            raise ValueError(f"policy_window ({self.policy_window!r}) must be null or an "
                             f"integer of at least the batch size ({self.batch_size})")
        if self.max_updates is not None and (not isinstance(self.max_updates, int)
                                             or self.max_updates < 0):
            raise ValueError(f"max_updates must be null or a non-negative integer, "
                             f"got {self.max_updates!r}")
        self.hidden = layer_widths("hidden", self.hidden)
        for option in ("normalize_obs", "behaviour_log_prob"):
            if getattr(self, option) and self.method != "airl":
                raise ValueError(f"{option} is implemented for AIRL only")


class DiscriminatorUpdate:
    """One discriminator step on a fresh expert batch and a fresh policy batch."""

    def __init__(self, loss, optimizer, expert_buffer, policy_buffer, batch_size: int,
                 policy_window: int | None = None, max_updates: int | None = None,
                 compile: bool = False):
        self.loss, self.optimizer = loss, optimizer
        self.expert_buffer, self.policy_buffer = expert_buffer, policy_buffer
        self.batch_size, self.policy_window = batch_size, policy_window
        self.max_updates = max_updates
        self.updates = 0
        # fresh batches of one size: one graph, no recompiles
        self._forward_backward = (torch.compile(self._forward_backward_eager, dynamic=False)
                                  if compile else self._forward_backward_eager)

    def _forward_backward_eager(self, batch: TensorDict) -> TensorDict:
        out = self.loss(batch)
        sum(out[k] for k in D_LOSSES).backward()
        return out.detach()

    @property
    def steps_taken(self) -> int:
        """Optimizer steps so far: Adam's own counter, so a resumed run keeps its count."""
        for state in self.optimizer.state.values():
            return int(state["step"])
        return 0

    def policy_indices(self) -> torch.Tensor:
        """Storage indices of D's policy batch: uniform over the buffer, or over its last
        ``policy_window`` transitions (the buffer is a ring: the newest sits before the one
        the next write goes to, ``write_count`` modulo its length once it is full)."""
        n = len(self.policy_buffer)
        if self.policy_window is None or self.policy_window >= n:
            return torch.randint(n, (self.batch_size,))
        age = torch.randint(self.policy_window, (self.batch_size,))  # 0: the newest
        return (self.policy_buffer.write_count - 1 - age) % n

    def batch(self) -> TensorDict:
        """D's batch: ``{"expert": ..., "policy": ...}``. The policy half is read from the
        storage directly: the generator's buffer would relabel it with LearnedReward, which D
        does not use."""
        idx = self.policy_indices()  # drawn first, then the expert's (the runs' RNG order)
        policy = self.policy_buffer.storage[idx]
        return TensorDict({"expert": self.expert_buffer.sample(self.batch_size),
                           "policy": policy}, [])

    def __call__(self):
        if self.max_updates is not None and self.steps_taken >= self.max_updates:
            return None  # D is frozen: nothing to train or log
        batch = self.batch()
        name, step = type(self.loss).__name__, self.updates
        self.optimizer.zero_grad(set_to_none=True)
        params = optimizer_params(self.optimizer)
        out = self._forward_backward(batch)
        check_losses_and_grads({k: out[k] for k in D_LOSSES}, {"discriminator": params}, name, step)
        self.optimizer.step()
        check_finite("parameter of discriminator", norm_of(params), name, step, state_is_good=False)
        self.updates += 1
        return out


__all__ = ["DiscriminatorConfig", "DiscriminatorUpdate", "METHODS", "D_LOSSES"]
