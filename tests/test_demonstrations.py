"""Demonstration datasets: TED layout, integrity checks, shape checks, replay buffers."""
import json

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from airl_torchrl import make_env
from airl_torchrl.data import (
    DemonstrationError,
    collect_demonstrations,
    from_ted,
    load_demonstrations,
    save_demonstrations,
)
from airl_torchrl.io import CorruptFileError


def scripted_up_policy(td):
    td["action"] = torch.tensor([0.0, 1.0]).expand(*td.batch_size, 2).clone()
    return td


@pytest.fixture(scope="module")
def maze_demos():
    env = make_env("PointMazeLeft-v0", seed=0)
    return collect_demonstrations(env, [scripted_up_policy], n_trajectories=3)


def test_collect_gives_whole_ted_trajectories(maze_demos):
    data, returns = maze_demos
    assert data.shape == (300,)
    assert len(returns) == 3
    for key in ["observation", "action", ("next", "observation"), ("next", "reward"),
                ("next", "terminated"), ("next", "truncated")]:
        assert key in data.keys(include_nested=True)
    # next observation of step t is the observation of step t+1 inside an episode
    ep0 = data[data["episode"] == 0]
    torch.testing.assert_close(ep0["next", "observation"][:-1], ep0["observation"][1:])
    assert ep0["next", "truncated"][-1].item() and not ep0["next", "terminated"].any()
    np.testing.assert_allclose(returns[0], float(ep0["next", "reward"].sum()), rtol=1e-5)


def test_subsampling_keeps_every_kth_step():
    env = make_env("PointMazeLeft-v0", seed=0)
    data, _ = collect_demonstrations(env, [scripted_up_policy], 2, subsample=20,
                                     generator=torch.Generator().manual_seed(0))
    for ep in (0, 1):
        steps = data[data["episode"] == ep]["step"]
        assert len(steps) == 5
        assert (steps.diff() == 20).all() and 0 <= int(steps[0]) < 20


def test_round_trip_and_replay_buffer(maze_demos, tmp_path):
    data, returns = maze_demos
    path = save_demonstrations(tmp_path / "d", data, {"env_id": "PointMazeLeft-v0",
                                                       "expert_returns": returns})
    demos = load_demonstrations(path, env=make_env("PointMazeLeft-v0"))
    assert demos.metadata["env_id"] == "PointMazeLeft-v0"
    assert demos.metadata["num_transitions"] == 300
    assert {"torch", "torchrl", "gymnasium"} <= set(demos.metadata["versions"])
    torch.testing.assert_close(demos.data["observation"].clone(), data["observation"])
    rb = demos.replay_buffer(batch_size=32)
    assert len(rb) == 300 and rb.sample().shape == (32,)
    # only the keys asked for (those present): what a discriminator reads
    narrow = demos.replay_buffer(batch_size=8, keys=["observation", ("next", "observation"),
                                                     "weight"]).sample()
    assert set(narrow.keys(True, True)) == {"observation", ("next", "observation"), "index"}
    with pytest.raises(ValueError, match="none of the keys"):
        demos.replay_buffer(batch_size=8, keys=["not_there"])


def test_existing_dataset_is_not_overwritten(maze_demos, tmp_path):
    data, _ = maze_demos
    save_demonstrations(tmp_path / "d", data, {"env_id": "PointMazeLeft-v0"})
    with pytest.raises(FileExistsError, match="overwrite"):
        save_demonstrations(tmp_path / "d", data, {"env_id": "PointMazeLeft-v0"})
    save_demonstrations(tmp_path / "d", data[:10], {"env_id": "x"}, overwrite=True)
    assert load_demonstrations(tmp_path / "d").num_transitions == 10


def test_shape_mismatch_names_both_shapes(maze_demos, tmp_path):
    data, _ = maze_demos
    save_demonstrations(tmp_path / "d", data, {"env_id": "PointMazeLeft-v0"})
    with pytest.raises(DemonstrationError, match=r"observation shape \(3,\).*\(11,\)"):
        load_demonstrations(tmp_path / "d", env=make_env("Hopper-v5"))


def test_action_shape_mismatch(tmp_path):
    n = 5
    td = TensorDict({"observation": torch.zeros(n, 3), "action": torch.zeros(n, 4),
                     ("next", "observation"): torch.zeros(n, 3), ("next", "reward"): torch.zeros(n, 1),
                     ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
                     ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
                     ("next", "truncated"): torch.zeros(n, 1, dtype=torch.bool)}, [n])
    demos = from_ted(td, "mine")
    with pytest.raises(DemonstrationError, match=r"action shape \(4,\).*\(2,\)"):
        demos.check_env(make_env("PointMazeLeft-v0"))


def test_missing_dataset(tmp_path):
    with pytest.raises(CorruptFileError, match="does not exist"):
        load_demonstrations(tmp_path / "nope")


def test_truncated_dataset_is_detected(maze_demos, tmp_path):
    data, _ = maze_demos
    path = save_demonstrations(tmp_path / "d", data, {"env_id": "PointMazeLeft-v0"})
    f = path / "data" / "observation.memmap"
    f.write_bytes(f.read_bytes()[:100])
    with pytest.raises(CorruptFileError, match="truncated or corrupt.*observation"):
        load_demonstrations(path)


def test_corrupt_dataset_is_detected(maze_demos, tmp_path):
    data, _ = maze_demos
    path = save_demonstrations(tmp_path / "d", data, {"env_id": "PointMazeLeft-v0"})
    f = path / "data" / "action.memmap"
    raw = bytearray(f.read_bytes())
    raw[7] ^= 0xFF
    f.write_bytes(bytes(raw))
    with pytest.raises(CorruptFileError, match="action"):
        load_demonstrations(path)
    (path / "metadata.json").write_text("{ not json")
    with pytest.raises(CorruptFileError, match="metadata.json"):
        load_demonstrations(path)


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_demonstrations_are_rejected(maze_demos, tmp_path, bad):
    data, _ = maze_demos
    data = data.clone()
    data["next", "reward"][5] = bad
    with pytest.raises(DemonstrationError, match="non-finite.*reward"):
        save_demonstrations(tmp_path / "d", data, {"env_id": "PointMazeLeft-v0"})
    with pytest.raises(DemonstrationError, match="non-finite"):
        from_ted(data, "PointMazeLeft-v0")


def test_user_ted_without_required_keys(maze_demos):
    from airl_torchrl.data import TED_KEYS

    data, _ = maze_demos
    for key in TED_KEYS:  # each of the seven is required
        with pytest.raises(DemonstrationError, match="lacks TED keys"):
            from_ted(data.exclude(key), "PointMazeLeft-v0")


def test_user_ted_of_other_dtypes_or_shapes_is_refused_with_the_fix(maze_demos):
    """numpy's float64, bare [N] flags or rewards, or s' shaped unlike s fail in from_ted (and
    so in save_demonstrations), not later in a loss."""
    data, _ = maze_demos
    from_ted(data, "PointMazeLeft-v0")  # the layout itself passes
    n = data.shape[0]
    cases = [("observation", data["observation"].double(), "float32, got torch.float64"),
             (("next", "reward"), data["next", "reward"].reshape(n), r"shape \[\d+, 1\]"),
             (("next", "terminated"), data["next", "terminated"].float(), "bool"),
             (("next", "done"), data["next", "done"].reshape(n), r"\.reshape"),
             (("next", "observation"), data["next", "observation"][:, :2], "the observation")]
    for key, value, match in cases:
        bad = data.clone()
        del bad[key]
        bad[key] = value
        with pytest.raises(DemonstrationError, match=match):
            from_ted(bad, "PointMazeLeft-v0")


def test_subsampling_keeps_the_terminal_transition():
    env = make_env("InvertedPendulum-v5", seed=0)
    torch.manual_seed(0)
    random_policy = lambda td: td.set("action", env.action_spec.rand(td.batch_size))  # noqa: E731
    data, _ = collect_demonstrations(env, [random_policy], 3, subsample=20,
                                     deterministic=False, generator=torch.Generator().manual_seed(1))
    for ep in range(3):
        traj = data[data["episode"] == ep]
        assert traj["next", "terminated"][-1].item()  # the fall is kept whatever the offset


def test_resaving_with_loaded_metadata_keeps_computed_fields(maze_demos, tmp_path):
    data, _ = maze_demos
    demos = load_demonstrations(save_demonstrations(tmp_path / "a", data, {"env_id": "PointMazeLeft-v0"}))
    save_demonstrations(tmp_path / "b", demos.data[:10], demos.metadata)
    again = load_demonstrations(tmp_path / "b")
    assert again.num_transitions == 10 and again.metadata["num_transitions"] == 10


def test_dacs_view_subsamples_each_trajectory_and_keeps_the_terminal_one():
    """``demos.subsample=k``: every k-th transition of each trajectory from an offset in
    [0, k), the terminal one always; the absorbing weights become 1/k."""
    from tensordict import TensorDict

    from airl_torchrl.configs import Demos
    from airl_torchrl.data import subsampled_view
    from airl_torchrl.imitation import load_expert_data

    def traj(e, T, terminal):
        term = torch.zeros(T, 1, dtype=torch.bool)
        term[-1] = terminal
        return TensorDict({"observation": torch.zeros(T, 3), "episode": torch.full((T,), e),
                           "step": torch.arange(T), "next": {"terminated": term}}, [T])

    data = torch.cat([traj(0, 50, True), traj(1, 47, False)], 0)
    view = subsampled_view(data, 20, seed=0)
    for e, T, terminal in ((0, 50, True), (1, 47, False)):
        steps = view["step"][view["episode"] == e].tolist()
        regular = steps[:-1] if terminal and steps[-1] == T - 1 else steps
        assert 0 <= regular[0] < 20 and all(b - a == 20 for a, b in zip(regular, regular[1:]))
        assert (steps[-1] == T - 1) == terminal or steps[-1] + 20 >= T
    assert subsampled_view(data, 1, seed=0) is data

    demos = load_expert_data(Demos(n_trajectories=4, subsample=20), "PointMazeLeft-v0", True)
    assert demos.metadata["subsample"] == 20
    # 4 trajectories of 100 steps that end at the time limit (no terminal, so no absorbing
    # transition): 5 transitions each
    assert int((demos.data["episode"] < 4).sum()) == demos.data.shape[0]
    assert demos.data.shape[0] == 4 * 5
