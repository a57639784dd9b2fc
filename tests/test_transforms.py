"""AbsorbingState and LearnedReward on hand-made transitions and real rollouts."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.utils import check_env_specs

from airl_torchrl import make_env
from airl_torchrl.transforms import AbsorbingState, LearnedReward, wrap_absorbing_demonstrations


def terminating_rollout(absorbing_steps=1, seed=0):
    # random actions topple the inverted pendulum within a few dozen steps (a termination)
    env = make_env("InvertedPendulum-v5", seed=seed, transforms=[AbsorbingState(absorbing_steps=absorbing_steps)])
    torch.manual_seed(seed)  # the random policy of rollout() draws from torch's generator
    return env, env.rollout(2000, break_when_any_done=True)


def test_absorbing_specs():
    env, _ = terminating_rollout()
    check_env_specs(env)
    assert env.observation_spec["observation"].shape[-1] == 4 + 1


def test_terminating_episode_enters_absorbing_state_and_bootstraps():
    _, td = terminating_rollout()
    ind, next_ind = td["observation"][:, -1], td["next", "observation"][:, -1]
    T = td.shape[0]
    # real states until the termination, then s_a -> s_a once, ending by truncation
    assert (ind[:-1] == 0).all() and ind[-1] == 1
    assert (next_ind[:-2] == 0).all() and (next_ind[-2:] == 1).all()
    assert not td["next", "terminated"].any()               # never terminal: critics bootstrap
    assert not td["next", "done"][:-1].any() and td["next", "truncated"][-1].item()
    absorbing = torch.zeros(5)
    absorbing[-1] = 1
    torch.testing.assert_close(td["next", "observation"][-2], absorbing)
    assert td["next", "reward"][-1].item() == 0.0           # no env reward from s_a
    assert T < 200


def test_absorbing_steps_counts_absorbing_transitions():
    _, td1 = terminating_rollout(absorbing_steps=1)
    _, td3 = terminating_rollout(absorbing_steps=3)
    assert td3.shape[0] == td1.shape[0] + 2
    assert (td3["observation"][-3:, -1] == 1).all()


def test_truncated_episode_never_gets_an_absorbing_state():
    env = make_env("PointMazeLeft-v0", seed=0, transforms=[AbsorbingState()])
    td = env.rollout(500, break_when_any_done=True)
    assert td.shape[0] == 100
    assert (td["observation"][:, -1] == 0).all() and (td["next", "observation"][:, -1] == 0).all()
    assert td["next", "truncated"][-1].item() and not td["next", "terminated"].any()


def test_bad_absorbing_steps():
    with pytest.raises(ValueError, match="absorbing_steps"):
        AbsorbingState(absorbing_steps=0)


def ted(obs, terminated, truncated, episode):
    n = len(obs)
    obs = torch.tensor(obs, dtype=torch.float32)
    return TensorDict({
        "observation": obs[:, :1], "action": torch.ones(n, 1),
        ("next", "observation"): obs[:, 1:], ("next", "reward"): torch.ones(n, 1),
        ("next", "terminated"): torch.tensor(terminated).reshape(n, 1),
        ("next", "truncated"): torch.tensor(truncated).reshape(n, 1),
        ("next", "done"): (torch.tensor(terminated) | torch.tensor(truncated)).reshape(n, 1),
        "episode": torch.tensor(episode), "step": torch.tensor([0, 1, 0, 1])}, [n])


@pytest.mark.parametrize("device", ["cpu", pytest.param(
    "cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a GPU"))])
def test_wrap_absorbing_demonstrations_by_hand(device):
    # episode 0 terminates at its 2nd step, episode 1 is truncated at its 2nd step
    data = ted([[1.0, 2.0], [2.0, 3.0], [5.0, 6.0], [6.0, 7.0]],
               [False, True, False, False], [False, False, False, True], [0, 0, 1, 1])
    out = wrap_absorbing_demonstrations(data.to(device), subsample=20)
    assert out["weight"].device.type == device
    out = out.cpu()
    assert out.shape[0] == 5  # one s_a -> s_a transition added for the one termination
    s_a = torch.tensor([0.0, 1.0])
    ep0 = out[out["episode"] == 0]
    torch.testing.assert_close(ep0["observation"], torch.tensor([[1.0, 0.0], [2.0, 0.0], [0.0, 1.0]]))
    torch.testing.assert_close(ep0["next", "observation"][1:], torch.stack([s_a, s_a]))
    assert ep0["action"][-1].item() == 0.0 and ep0["next", "reward"][-1].item() == 0.0
    assert not out["next", "terminated"].any()
    assert ep0["next", "truncated"][-1].item() and not ep0["next", "done"][1].item()
    torch.testing.assert_close(ep0["weight"].flatten(), torch.tensor([1.0, 1 / 20, 1 / 20]))
    ep1 = out[out["episode"] == 1]  # truncation: no absorbing state
    assert (ep1["observation"][:, -1] == 0).all() and (ep1["weight"] == 1).all()
    assert ep1["next", "truncated"][-1].item()
    with pytest.raises(ValueError, match="already wrapped"):
        wrap_absorbing_demonstrations(out)


def test_learned_reward_relabels_samples_and_never_touches_storage():
    env = make_env("PointMazeLeft-v0", seed=0)
    data = env.rollout(50)
    stored = data["next", "reward"].clone()
    calls = []

    def reward_fn(td):
        calls.append(td.shape[0])
        return td["observation"][..., :1] * 10  # depends on s: checks the right entry is read

    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100), batch_size=8,
                                transform=LearnedReward(reward_fn))
    rb.extend(data)
    batch = rb.sample()
    torch.testing.assert_close(batch["next", "reward"], batch["observation"][:, :1] * 10)
    sliced = rb[0:10]  # slice indexing hands the transform a view of the storage
    torch.testing.assert_close(sliced["next", "reward"], data["observation"][:10, :1] * 10)
    torch.testing.assert_close(rb.storage[:50]["next", "reward"], stored)
    assert calls == [8, 10]


def maze_env_reward(td):
    """PointMazeLeft's own reward: -||s - goal|| - 0.001 ||a||^2, computed before the step."""
    goal = torch.tensor([0.3, 0.5, 0.0])
    return (-(td["observation"] - goal).norm(dim=-1, keepdim=True)
            - 1e-3 * td["action"].pow(2).sum(-1, keepdim=True))


@pytest.mark.parametrize("out_key", [("next", "reward"), ("next", "r_learned")])
def test_learned_reward_env_transform_keeps_env_reward(out_key):
    """The learned reward replaces the env's, which is kept under env_reward, or, under a key
    of its own, is added beside it; the specs declare what it writes (check_env_specs)."""
    reward_module = torch.nn.Linear(3, 1)
    lr = LearnedReward(lambda td: reward_module(td["observation"]), out_key=out_key, frozen=False)
    env = make_env("PointMazeLeft-v0", seed=0, transforms=[lr])
    check_env_specs(env)
    td = env.rollout(20)
    with torch.no_grad():
        torch.testing.assert_close(td[out_key], reward_module(td["observation"]))
    torch.testing.assert_close(td["next", "env_reward"], maze_env_reward(td), rtol=1e-5, atol=1e-5)
    if out_key != ("next", "reward"):  # the env's reward is left as it is
        torch.testing.assert_close(td["next", "reward"], maze_env_reward(td), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(td["next", "episode_reward"][-1], td["next", "reward"].sum(0), rtol=1e-5, atol=1e-5)


def test_frozen_module_and_bad_reward_shape():
    m = torch.nn.Linear(3, 1)
    LearnedReward(lambda td: m(td["observation"]), frozen=True)
    frozen = LearnedReward(m, frozen=True)
    assert not any(p.requires_grad for p in m.parameters()) and frozen.reward_fn is m
    bad = LearnedReward(lambda td: td["observation"])
    env = make_env("PointMazeLeft-v0", seed=0)
    with pytest.raises(ValueError, match="shape"):
        bad(env.rollout(3))


# ------------------------------------------------------------------ batched envs, partial resets
def _step_until(env, td, cond, limit=500):
    """Step ``env`` with random actions (step_and_maybe_reset) until ``cond(data)``."""
    for _ in range(limit):
        data, td = env.step_and_maybe_reset(env.rand_action(td))
        if cond(data):
            return data, td
    raise AssertionError("condition never met")


@pytest.mark.parametrize("where", ["inside", "outside"])
def test_absorbing_state_on_a_batched_env_with_partial_resets(where):
    """In each env of a SerialEnv (make_env's num_envs) or on the batched env itself: an env
    that terminates goes to s_a, then s_a -> s_a ends it by truncation and it alone is reset;
    the other env's episode goes on. A partial reset leaves an absorbing env absorbing."""
    from torchrl.envs import GymEnv, SerialEnv, TransformedEnv

    torch.manual_seed(0)
    if where == "inside":
        env = make_env("InvertedPendulum-v5", seed=0, num_envs=2, transforms=[AbsorbingState()])
    else:
        env = TransformedEnv(SerialEnv(2, lambda: GymEnv("InvertedPendulum-v5")), AbsorbingState())
        env.set_seed(0)
    td = env.reset()

    def one_absorbing(data):  # exactly one env has just entered s_a
        return int(data["next", "observation"][:, -1].sum()) == 1 and not data["observation"][:, -1].any()

    data, td = _step_until(env, td, one_absorbing)
    i = int(data["next", "observation"][:, -1].argmax())
    other = 1 - i
    assert not data["next", "terminated"].any() and not data["next", "done"].any()
    # a reset of the other env alone keeps env i in s_a, with its count
    partial = td.clone()
    partial["_reset"] = torch.tensor([other == 0, other == 1]).reshape(2, 1)
    reset = env.reset(partial)
    assert reset["observation"][i, -1] == 1 and reset["observation"][other, -1] == 0
    assert reset["absorbing_count"][i].item() == td["absorbing_count"][i].item()
    # s_a -> s_a, then the episode ends by truncation for env i only
    data, td = env.step_and_maybe_reset(env.rand_action(td))
    assert data["observation"][i, -1] == 1 and data["next", "observation"][i, -1] == 1
    assert data["next", "truncated"][i].item() and not data["next", "terminated"].any()
    assert data["next", "reward"][i].item() == 0.0
    assert td["observation"][i, -1] == 0  # env i starts afresh
    if not data["next", "done"][other].item():
        assert data["next", "observation"][other, -1] == 0
        torch.testing.assert_close(td["observation"][other], data["next", "observation"][other])
    env.close()


def test_learned_reward_on_a_batched_env_scores_each_envs_transitions():
    """Env mode on make_env's num_envs=2: every step's reward is the learned reward of that
    env's own transition, across the resets of one env while the other goes on."""
    reward_module = torch.nn.Linear(5, 1)
    lr = lambda i: [AbsorbingState(), LearnedReward(  # noqa: E731
        lambda td: reward_module(td["observation"]), frozen=True)]
    env = make_env("InvertedPendulum-v5", seed=0, num_envs=2, transforms=lr)
    torch.manual_seed(1)
    data = env.rollout(120, break_when_any_done=False)
    assert data["next", "done"].any(-1).any()  # an env was reset on the way
    with torch.no_grad():
        torch.testing.assert_close(data["next", "reward"], reward_module(data["observation"]))
    env.close()


def test_batched_env_inputs_are_checked():
    with pytest.raises(ValueError, match="num_envs must be a positive integer"):
        make_env("Pendulum-v1", num_envs=0)
    with pytest.raises(ValueError, match="batched must be one of"):
        make_env("Pendulum-v1", num_envs=2, batched="threads")
