"""recipes/bench_loops.py composes a valid config for every loop and setting, and each setting
sets what it names (the benchmark itself is timed by hand, never in tests)."""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))
import bench_loops  # noqa: E402

from airl_torchrl.cli import compose  # noqa: E402


@pytest.mark.parametrize("loop", ["sac", "airl", "dac_td3"])
@pytest.mark.parametrize("setting", list(bench_loops.LEVERS))
def test_every_loop_and_setting_composes(loop, setting):
    name, overrides = bench_loops.loop_config(loop, "Hopper-v5", setting, 1000, 2)
    cfg = compose(name, overrides)
    expected = {"plain": {}, **bench_loops.LEVERS}[setting]
    for key, value in expected.items():
        section, field = key.split(".")
        if loop == "sac" and section == "discriminator":  # SAC has no D: the lever is left out
            assert section not in cfg
            continue
        assert cfg[section][field] == value, (key, cfg[section][field])
    if setting == "plain":  # the baseline, whatever the configs' defaults
        assert cfg["trainer"]["collector"] == "torchrl" and cfg["agent"]["sac_loss"] == "torchrl"
        assert cfg["agent"]["fused_optimizer"] is False and cfg["agent"]["backward"] == "autograd"
        assert loop == "sac" or cfg["discriminator"]["backward"] == "autograd"
    assert cfg["agent"]["hidden"] == [256, 256] and cfg["trainer"]["batch_size"] == 256
