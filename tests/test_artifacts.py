"""The shipped experts and demonstration sets: present, loadable, and as good as recorded."""
import json

import pytest

from airl_torchrl import make_env
from airl_torchrl.agents import load_policy
from airl_torchrl.artifacts import ROOT, demos_path, expert_path, list_artifacts
from airl_torchrl.data import load_demonstrations
from airl_torchrl.evaluation import evaluate

REQUIRED = ["PointMazeLeft-v0", "PointMazeRight-v0", "Hopper-v5", "HalfCheetah-v5", "Walker2d-v5",
            "CustomAnt-v0", "DisabledAnt-v0", "Ant-v5"]
SHIPPED = sorted(p.stem for p in (ROOT / "experts").glob("*.pt"))


@pytest.mark.parametrize("env_id", REQUIRED)
def test_required_artifacts_are_shipped(env_id):
    assert expert_path(env_id).is_file()
    assert (demos_path(env_id) / "metadata.json").is_file()


@pytest.mark.parametrize("env_id", SHIPPED)
def test_shipped_expert_reproduces_its_recorded_return(env_id):
    env = make_env(env_id, seed=123)
    policy = load_policy(expert_path(env_id), env)
    info = json.loads((ROOT / "experts" / f"{env_id}.json").read_text())
    recorded = policy.metadata["eval_return"]
    got = evaluate(env, policy, episodes=3)["return"]
    # the maze is nearly deterministic; Hopper's expert falls now and then (10 episodes: 2975 +- 82)
    tolerance = 0.5 if env_id.startswith("PointMaze") else 0.25 * abs(recorded)
    assert abs(got - recorded) < tolerance, (got, recorded)
    assert info["command"] and info["seed"] == policy.metadata["seed"]


@pytest.mark.parametrize("env_id", SHIPPED)
def test_shipped_demonstrations_have_provenance(env_id):
    demos = load_demonstrations(demos_path(env_id), env=make_env(env_id))
    meta = demos.metadata
    assert meta["env_id"] == env_id and meta["num_trajectories"] == len(meta["expert_returns"])
    assert meta["command"] and {"torch", "torchrl", "gymnasium", "mujoco"} <= set(meta["versions"])
    assert int(demos.data["episode"].max()) + 1 == meta["num_trajectories"]
    assert list_artifacts()["demos"][env_id]["num_transitions"] == demos.num_transitions


def test_missing_artifact_lists_what_is_shipped():
    with pytest.raises(FileNotFoundError, match="PointMazeLeft-v0"):
        expert_path("Pendulum-v1")  # an env no expert is shipped for
