"""Networks and policy modules."""
from airl_torchrl.modules.networks import (  # noqa: F401
    ObsNorm,
    find_obs_norm,
    make_deterministic_actor,
    make_gaussian_exploration,
    make_mlp,
    make_qvalue,
    make_state_value,
    make_tanh_gaussian_actor,
)
from airl_torchrl.modules.discriminators import AIRLDiscriminator, DACDiscriminator  # noqa: F401
from airl_torchrl.modules.mcp import (  # noqa: F401
    MCPNet,
    compose_primitives,
    make_mcp_actor,
    reset_gating,
    set_mcp_trainable,
)
