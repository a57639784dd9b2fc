"""TorchRL transforms: DAC's absorbing states and relabeling with a learned reward."""
from airl_torchrl.transforms.absorbing import (  # noqa: F401
    AbsorbingState,
    absorbing_indicator,
    wrap_absorbing_demonstrations,
)
from airl_torchrl.transforms.learned_reward import ENV_REWARD_KEY, LearnedReward  # noqa: F401
from airl_torchrl.transforms.random_start import RandomStartStates  # noqa: F401
from airl_torchrl.transforms.demo_start import DemoStartStates, set_state_from_observation  # noqa: F401
