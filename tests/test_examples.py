"""examples/compose_airl_sac.py: a loop of one's own composing AIRLLoss + AbsorbingState +
LearnedReward with TorchRL's SACLoss, Collector, ParallelEnv and replay buffer trains,
relabels sampled batches and leaves the stored env rewards alone."""
import importlib.util
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from airl_torchrl.envs.point_maze import CTRL_COST, GOAL

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "compose_airl_sac.py"
TINY = ["--steps", "300", "--warmup", "100", "--batch-size", "64", "--hidden", "32"]


def load_example():
    spec = importlib.util.spec_from_file_location("compose_airl_sac", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("num_envs", [1, 4])
def test_composed_airl_sac_trains_and_relabels_without_touching_stored_rewards(num_envs):
    torch.set_num_threads(1)
    out = load_example().main([*TINY, "--num-envs", str(num_envs)])
    assert math.isfinite(out["loss_discriminator"]) and out["loss_discriminator"] > 0
    assert math.isfinite(out["return"]) and math.isfinite(out["return_learned"])
    buffer, airl = out["buffer"], out["airl"]
    assert len(buffer) == 300
    stored = buffer.storage[: len(buffer)]  # the storage itself, without the buffer's transform
    assert (stored["observation"][:, -1] == 0).all()  # AbsorbingState's indicator (never s_a here)
    # the stored rewards are PointMaze's own: -||s - goal|| - c ||a||^2
    env_reward = (-(stored["observation"][:, :-1] - torch.tensor(GOAL, dtype=torch.float32)).norm(dim=-1)
                  - CTRL_COST * stored["action"].pow(2).sum(-1)).unsqueeze(-1)
    torch.testing.assert_close(stored["next", "reward"], env_reward, rtol=1e-4, atol=1e-5)
    if num_envs > 1:  # the transitions come from 4 envs (their own trajectories)
        assert stored["collector", "traj_ids"].unique().numel() >= num_envs
    before = stored["next", "reward"].clone()
    batch, info = buffer.sample(return_info=True)
    idx = torch.as_tensor(info["index"])
    # a sampled batch carries r_psi(s) of the current discriminator, not the env reward ...
    torch.testing.assert_close(batch["next", "reward"], airl.reward(stored[idx]))
    assert not torch.allclose(batch["next", "reward"], before[idx])
    # ... and sampling changed nothing in the storage
    assert torch.equal(buffer.storage[: len(buffer)]["next", "reward"], before)


def test_example_help_runs_as_a_script():
    out = subprocess.run([sys.executable, str(EXAMPLE), "--help"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0 and "--num-envs" in out.stdout
