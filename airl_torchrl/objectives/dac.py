"""DAC's discriminator loss (thesis 3.1, 3.3.2; Kostrikov et al. 2019).

    logit D(s, a) = MLP([s, a])
    L = -E_E[w log D] - E_pi[log(1 - D)] + L_gp      (expert 1, policy 0)
Generator reward: log D - log(1 - D) = logit D, positive and negative (no survival bias).
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase

from airl_torchrl.modules.discriminators import DACDiscriminator
from airl_torchrl.modules.networks import MLPPenaltyGrads
from airl_torchrl.objectives.adversarial import AdversarialLoss


class DACLoss(AdversarialLoss):
    uses_next_observation = uses_terminated = False  # D(s, a)

    def __init__(self, discriminator: DACDiscriminator, *, gp_weight: float = 10.0,
                 closed_form_gp: bool = True):
        super().__init__(discriminator, gp_weight=gp_weight, closed_form_gp=closed_form_gp)

    def _score_parts(self, both, terminated, mix, terminated_mix):
        """The MLP on [s, a] over the batch and the penalty's points, one pass."""
        m, n_obs = both[0].shape[0], both[0].shape[-1]
        x = torch.cat(both, -1)
        if mix is not None:
            x = torch.cat([x, torch.cat(mix, -1)])
        n = 0 if mix is None else mix[0].shape[0]  # the penalty's rows come last
        net = MLPPenaltyGrads(self.discriminator.net, x, n)
        grads = None if mix is None else tuple(net.input_grad.split([n_obs, x.shape[-1] - n_obs], -1))

        def backward(d_score, d_grads):
            v = x[:0]  # no penalty rows
            if mix is not None:  # the penalty's rows carry no score cotangent
                d_score = torch.cat([d_score, d_score.new_zeros(n, 1)])
                v = torch.cat(d_grads, -1)
            net.backward(d_score, v)

        return net.y[:m], grads, backward

    @torch.no_grad()
    def reward(self, transitions: TensorDictBase) -> torch.Tensor:
        """log D - log(1 - D) for a batch of transitions (for ``LearnedReward``)."""
        return self.logits(transitions)
