"""TorchRL LossModules of the thesis: off-policy AIRL's and DAC's discriminator losses, and a
faster drop-in for TorchRL's SACLoss."""
from airl_torchrl.objectives.adversarial import AdversarialLoss  # noqa: F401
from airl_torchrl.objectives.airl import GENERATOR_REWARDS, IMPLEMENTATIONS, AIRLLoss  # noqa: F401
from airl_torchrl.objectives.dac import DACLoss  # noqa: F401
from airl_torchrl.objectives.sac_fast import FastSACLoss  # noqa: F401
