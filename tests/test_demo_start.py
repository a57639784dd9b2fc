"""Reset to demonstration states (DemoStartStates, demos.start_prob): the env starts exactly at
a drawn demonstration state and goes on from there, the share of such starts is prob, the
eval env keeps the env's start, and bad input is a named error."""
import numpy as np
import pytest
import torch

from airl_torchrl.configs import Demos
from airl_torchrl import make_env
from airl_torchrl.transforms import AbsorbingState, DemoStartStates, set_state_from_observation

GOAL = torch.tensor([0.3, 0.5])


def _maze(states, prob=1.0, seed=0, absorbing=True):
    starts = DemoStartStates(states, prob, generator=torch.Generator().manual_seed(seed))
    env = make_env("PointMazeLeft-v0", seed=0, transforms=[starts] + ([AbsorbingState()] if absorbing else []))
    return env, starts


def test_maze_starts_at_the_drawn_state_and_moves_on_from_it():
    state = torch.tensor([[0.55, 0.45, 0.0]])  # past the barrier's opening
    env, starts = _maze(state)
    td = env.reset()
    torch.testing.assert_close(td["observation"], torch.tensor([0.55, 0.45, 0.0, 0.0]))  # indicator 0
    assert starts.last_start == 0
    roll = env.rollout(3, auto_reset=False, tensordict=td)
    # the first reward is the true one at the drawn state: -||s - goal|| - 0.001 ||a||^2
    a = roll["action"][0]
    expected = -(state[0, :2] - GOAL).norm() - 1e-3 * a.square().sum()
    torch.testing.assert_close(roll["next", "reward"][0, 0], expected, atol=1e-5, rtol=0)
    # the particle moves on from there (at most 5 physics steps of 0.01 s per env step)
    assert (roll["next", "observation"][0, :2] - state[0, :2]).norm() < 0.05
    assert roll["step_count"][0].item() == 0  # the episode counts its steps from the reset


def test_share_of_demonstration_starts_is_prob_and_seeded():
    states = torch.tensor([[0.1, 0.5, 0.0], [0.5, 0.1, 0.0]])
    env, starts = _maze(states, prob=0.5, absorbing=False)
    draws = []
    for _ in range(200):
        obs = env.reset()["observation"]
        draws.append(starts.last_start)
        if starts.last_start is None:  # the env's own start: (0.3, 0, 0)
            torch.testing.assert_close(obs, torch.tensor([0.3, 0.0, 0.0]), atol=1e-3, rtol=0)
        else:
            torch.testing.assert_close(obs, states[starts.last_start])
    from_demos = [d for d in draws if d is not None]
    assert 70 <= len(from_demos) <= 130 and set(from_demos) == {0, 1}
    env2, starts2 = _maze(states, prob=0.5, absorbing=False)
    again = []
    for _ in range(200):
        env2.reset()
        again.append(starts2.last_start)
    assert again == draws  # the same generator seed, the same starts
    env0, starts0 = _maze(states, prob=0.0, absorbing=False)
    env0.reset()
    assert starts0.last_start is None


def test_hopper_state_round_trip():
    env = make_env("Hopper-v5", seed=0)
    td = env.rollout(20)
    target = td["next", "observation"][-1]  # a state away from the reset distribution
    gym_env = env.base_env._env
    env.reset()
    obs = set_state_from_observation(gym_env, target.double().numpy())
    np.testing.assert_allclose(obs, target.double().numpy(), atol=1e-6)
    starts = DemoStartStates(target[None], 1.0)
    env2 = make_env("Hopper-v5", seed=1, transforms=[starts])
    torch.testing.assert_close(env2.reset()["observation"], target)


def test_bad_input_is_a_named_error():
    with pytest.raises(ValueError, match=r"prob must be in \[0, 1\]"):
        DemoStartStates(torch.zeros(2, 3), prob=1.5)
    with pytest.raises(ValueError, match="non-empty"):
        DemoStartStates(torch.zeros(0, 3))
    env, _ = _maze(torch.zeros(2, 4))  # states with an absorbing indicator: one entry too many
    with pytest.raises(ValueError, match="4 entries.*has 3"):
        env.reset()
    pend = make_env("Pendulum-v1", transforms=[DemoStartStates(torch.zeros(1, 3))])
    with pytest.raises(NotImplementedError, match="PendulumEnv"):
        pend.reset()


def test_imitation_run_starts_training_episodes_from_the_demonstrations(tmp_path):
    from test_imitation import tiny_cfg

    from airl_torchrl.imitation import build_imitation_run, load_expert_data
    from airl_torchrl.transforms import absorbing_indicator

    cfg = tiny_cfg(tmp_path)
    cfg["demos"]["start_prob"] = 0.5
    trainer = build_imitation_run(cfg, 0, tmp_path / "s0")
    starts = [t for t in trainer.env.transform if isinstance(t, DemoStartStates)]
    assert len(starts) == 1 and starts[0].prob == 0.5
    assert not any(isinstance(t, DemoStartStates) for t in trainer.eval_env.transform)
    expert = load_expert_data(Demos(n_trajectories=3), "PointMazeLeft-v0", absorbing=True)
    obs = expert.data["observation"]
    real = obs[~absorbing_indicator(obs).squeeze(-1)][:, :-1]
    torch.testing.assert_close(starts[0].states, real)  # the real states, without the indicator
    trainer.train()  # trains with them
    cfg["demos"]["start_prob"] = -0.1
    with pytest.raises(ValueError, match="demos.start_prob"):
        build_imitation_run(cfg, 0, tmp_path / "s1")
