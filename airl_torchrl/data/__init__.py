"""Demonstration datasets (TED layout) and their loaders."""
from airl_torchrl.data.demonstrations import (  # noqa: F401
    FORMAT_VERSION,
    TED_KEYS,
    DemonstrationError,
    Demonstrations,
    collect_demonstrations,
    from_ted,
    load_demonstrations,
    save_demonstrations,
    subsample_trajectory,
    subsampled_view,
    validate_ted,
)
from airl_torchrl.data.replay import make_replay_buffer  # noqa: F401
