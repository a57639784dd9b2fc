"""recipes/bench_loops.py composes a valid config for every loop and setting, and each setting
sets what it names (the benchmark itself is timed by hand, never in tests)."""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))
import bench_loops  # noqa: E402

from airl_torchrl.cli import compose  # noqa: E402


@pytest.mark.parametrize("loop", ["sac", "airl", "dac_td3"])
@pytest.mark.parametrize("setting", list(bench_loops.SETTINGS))
def test_every_loop_and_setting_composes(loop, setting):
    """Each setting is the shipped config with the overrides it names (``default``: none)."""
    from airl_torchrl.configs import parse_composed

    name, overrides = bench_loops.loop_config(loop, "Hopper-v5", setting, 1000, 2)
    cfg = parse_composed(compose(name, overrides))
    shipped = parse_composed(compose(name, [o for o in overrides
                                            if o not in bench_loops.SETTINGS[setting]]))
    for override in bench_loops.SETTINGS[setting]:
        key, value = override.split("=")
        section, field = key.split(".")
        if loop == "sac" and section == "discriminator":  # SAC has no D: the lever is left out
            assert not hasattr(cfg, section)
            continue
        assert str(getattr(getattr(cfg, section), field)).lower() == value, override
    if setting == "default":  # the shipped configs' own speed settings
        assert cfg.agent.sac_loss == "fast" and not cfg.agent.compile and cfg.env.num_envs == 1
        assert cfg == shipped
    assert cfg.agent.hidden == (256, 256) and cfg.trainer.batch_size == 256


@pytest.mark.parametrize("loop", ["sac", "airl", "dac_td3"])
def test_device_option_puts_the_loop_on_that_device(loop):
    """--device cuda composes env.device=cuda, where the recipes put networks and buffers."""
    name, overrides = bench_loops.loop_config(loop, "Hopper-v5", "compile", 1000, 2, device="cuda")
    assert compose(name, overrides)["env"]["device"] == "cuda"
    name, overrides = bench_loops.loop_config(loop, "Hopper-v5", "default", 1000, 2)
    assert compose(name, overrides)["env"]["device"] == "cpu"


def test_paired_ratios_divide_round_by_round():
    # the baseline slows 2x in round 2, and so does the loop: a paired ratio sees no change
    rates = {"sb3_sac/sb3": [100.0, 50.0, 100.0], "sac/x": [150.0, 75.0, 140.0]}
    paired = bench_loops.paired_ratios(rates, "sb3_sac/sb3")
    assert paired["sb3_sac/sb3"] == {"median": 1.0, "min": 1.0, "max": 1.0}
    assert paired["sac/x"] == {"median": 1.5, "min": 1.4, "max": 1.5}
    # the ratio of medians would mix rounds: 140 / 100
    assert bench_loops.summary(rates["sac/x"])["median"] / bench_loops.summary(rates["sb3_sac/sb3"])["median"] == 1.4


def test_interleaved_bench_runs_its_rounds(monkeypatch, capsys):
    """--interleave builds every runner once, then runs one of each per round, in order, and
    reports the round-by-round ratios to SB3 and of AIRL to SAC."""
    import json

    calls = []
    rate = {"sb3_sac": 100.0, "sac": 130.0, "airl": 65.0}

    class Fake:
        def __init__(self, name):
            self.name = name
            calls.append(("build", name))

        def run(self, steps):
            calls.append(("run", self.name))
            return rate[self.name]

        def close(self):
            calls.append(("close", self.name))

    monkeypatch.setattr(bench_loops, "make_runner", lambda loop, setting, args: Fake(loop))
    monkeypatch.setattr(sys, "argv", ["bench_loops.py", "--loops", "sb3_sac", "sac", "airl",
                                      "--settings", "default", "--repeats", "2", "--interleave"])
    bench_loops.main()
    names = ["sb3_sac", "sac", "airl"]
    assert calls == ([("build", n) for n in names] + [("run", n) for n in names] * 2
                     + [("close", n) for n in names])
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["rounds"]["sac/default"] == [130.0, 130.0]
    assert result["paired_ratio_to_sb3"]["sac/default"]["median"] == pytest.approx(1.3)
    assert result["paired_airl_over_sac"]["default"]["median"] == pytest.approx(0.5)
