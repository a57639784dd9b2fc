"""DAC's discriminator loss (thesis 3.1, 3.3.2; Kostrikov et al. 2019).

    logit D(s, a) = MLP([s, a])
    L = -E_E[w log D] - E_pi[log(1 - D)] + L_gp      (expert 1, policy 0)
Generator reward: log D - log(1 - D) = logit D, positive and negative (no survival bias).
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase

from airl_torchrl.modules.discriminators import DACDiscriminator
from airl_torchrl.objectives.adversarial import AdversarialLoss


class DACLoss(AdversarialLoss):
    uses_next_observation = uses_terminated = False  # D(s, a)

    def __init__(self, discriminator: DACDiscriminator, *, gp_weight: float = 10.0,
                 gp_center: float = 1.0):
        super().__init__(discriminator, gp_weight=gp_weight, gp_center=gp_center)

    @torch.no_grad()
    def reward(self, transitions: TensorDictBase) -> torch.Tensor:
        """log D - log(1 - D) for a batch of transitions (for ``LearnedReward``)."""
        return self.logits(transitions)
