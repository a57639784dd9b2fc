"""Stepping the gymnasium env beneath a :func:`~airl_torchrl.envs.make_env` env directly: the
trainer's ``collector="lean"``.

Why: a TorchRL env step spends most of its time around the gymnasium step (spec encoding, the
transforms' hooks, done completion, ``step_mdp``, the reset check). Stepping the gymnasium env
directly saves ~0.3-0.55 ms per env step on a CPU, ~7 % of a SAC loop with one update per env
step (docs/performance_log.md, fifteenth session).

:class:`LeanStepper` writes out what make_env's transforms do to a step, for exactly that
composition: ``DoubleToFloat`` (float32 observations and rewards), optionally
:class:`~airl_torchrl.transforms.DemoStartStates` (its own reset hook is called) and
:class:`~airl_torchrl.transforms.absorbing.AbsorbingState`, ``StepCounter`` (no step limit),
``RewardSum`` (``episode_reward``) and ``InitTracker`` (``is_init``). It yields what
:class:`~airl_torchrl.trainer.DirectStepper` yields, bit for bit (tests/test_speedups.py), and
hands the policy what TorchRL's ``step_mdp`` would: the env's entries and whatever the policy
wrote at the previous step (its last action, a stateful policy's memory).
:func:`lean_plan` refuses every other env with :class:`LeanUnsupported`, saying why; the
trainer then steps that env with ``DirectStepper``.
"""
from __future__ import annotations

from typing import Callable

import gymnasium as gym
import torch
from tensordict import TensorDict
from torchrl.envs import (
    Compose,
    DoubleToFloat,
    EnvBase,
    GymEnv,
    InitTracker,
    RewardSum,
    StepCounter,
    TransformedEnv,
)
from torchrl.envs.utils import ExplorationType, set_exploration_type

from airl_torchrl.transforms.absorbing import AbsorbingState, absorbing_indicator
from airl_torchrl.transforms.demo_start import DemoStartStates

OBS, ACTION = "observation", "action"
FLAGS = ("done", "terminated", "truncated")


class LeanUnsupported(ValueError):
    """The env is not one :class:`LeanStepper` reproduces (the message says why)."""


def _transforms(env: TransformedEnv) -> list:
    t = env.transform
    return list(t) if isinstance(t, Compose) else [t]


def lean_plan(env: EnvBase) -> tuple[gym.Env, AbsorbingState | None, DemoStartStates | None]:
    """``(gymnasium env, AbsorbingState or None, DemoStartStates or None)`` of an env
    :class:`LeanStepper` can step; raises :class:`LeanUnsupported` otherwise."""
    if not (isinstance(env, TransformedEnv) and type(env.base_env) is GymEnv):
        raise LeanUnsupported(f"not a TransformedEnv over a GymEnv: {type(env).__name__}")
    base = env.base_env
    if tuple(env.batch_size) or base.wrapper_frame_skip != 1 or base.info_dict_reader:
        raise LeanUnsupported("a batched env, a frame skip or an info-dict reader")
    if env.device is not None and torch.device(env.device).type != "cpu":
        raise LeanUnsupported(f"an env on {env.device}: the lean stepper writes CPU tensors")
    gym_env = base._env
    if not isinstance(gym_env.observation_space, gym.spaces.Box):
        raise LeanUnsupported("a non-Box observation space")
    transforms = _transforms(env)
    # the imitation recipes' order: DoubleToFloat, [DemoStartStates], [AbsorbingState], ...
    demo_start = transforms.pop(1) if (len(transforms) > 1
                                       and type(transforms[1]) is DemoStartStates) else None
    absorbing = transforms.pop(1) if (len(transforms) > 1
                                      and type(transforms[1]) is AbsorbingState) else None
    kinds = [type(t) for t in transforms]
    if kinds != [DoubleToFloat, StepCounter, RewardSum, InitTracker]:
        raise LeanUnsupported("transforms other than make_env's: "
                              f"{[type(t).__name__ for t in _transforms(env)]}")
    counter = transforms[1]
    if counter.max_steps is not None:
        raise LeanUnsupported("a StepCounter with a step limit")
    for t in (absorbing, demo_start):
        if t is not None and t.obs_key != OBS:
            raise LeanUnsupported(f"{type(t).__name__} on {t.obs_key!r}")
    # the keys and dtypes this stepper writes must be the env's, entry for entry
    fake = env.fake_tensordict()
    expected = _expected_dtypes(absorbing is not None)
    actual = {k: v.dtype for k, v in fake.items(True, True)}
    if actual != expected:
        raise LeanUnsupported(f"the env's entries {actual} are not make_env's {expected}")
    return gym_env, absorbing, demo_start


def _expected_dtypes(absorbing: bool) -> dict:
    flags = {k: torch.bool for k in FLAGS}
    state = {OBS: torch.float32, "step_count": torch.int64, "episode_reward": torch.float32,
             "is_init": torch.bool, **flags}
    if absorbing:
        state[AbsorbingState.COUNT_KEY] = torch.int64
    out = {**state, ACTION: torch.float32, ("next", "reward"): torch.float32}
    out.update({("next", k): v for k, v in state.items()})
    return out


class LeanStepper:
    """:class:`~airl_torchrl.trainer.DirectStepper`'s transitions (random actions for the first
    ``random_frames``, then ``policy`` in RANDOM exploration mode; unbatched, the env's keys and
    the action), from the gymnasium env beneath ``env`` (see the module docstring)."""

    def __init__(self, env: EnvBase, policy: Callable, total_frames: int, random_frames: int = 0):
        self.gym_env, absorbing, self.demo_start = lean_plan(env)
        self.absorbing = absorbing is not None
        self.absorbing_steps = absorbing.absorbing_steps if absorbing is not None else None
        self.env, self.policy = env, policy
        self.action_spec = env.action_spec
        # DoubleToFloat's inverse: the action reaches gymnasium in the base env's dtype
        self._gym_action_dtype = env.base_env.action_spec.dtype
        self.total_frames, self.random_frames = total_frames, random_frames
        n_obs = int(env.observation_spec[OBS].shape[-1])
        self._s_a = torch.zeros(n_obs)  # DAC's absorbing state: zeros, indicator 1
        self._s_a[-1] = 1.0

    def _obs(self, raw) -> torch.Tensor:
        # DoubleToFloat; a copy of gym's array
        return self._with_indicator(torch.tensor(raw, dtype=torch.float32))

    def _with_indicator(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.cat([obs, obs.new_zeros(1)]) if self.absorbing else obs

    def _reset(self) -> dict:
        raw, _ = self.gym_env.reset()
        obs = torch.tensor(raw, dtype=torch.float32)
        if self.demo_start is not None:  # its own reset hook: the same draws, the same state
            obs = self.demo_start._reset(None, TensorDict({OBS: obs}, [])).get(OBS)
        state = {OBS: self._with_indicator(obs), "step_count": torch.zeros(1, dtype=torch.int64),
                 "episode_reward": torch.zeros(1), "is_init": torch.ones(1, dtype=torch.bool),
                 **{k: torch.zeros(1, dtype=torch.bool) for k in FLAGS}}
        if self.absorbing:
            state[AbsorbingState.COUNT_KEY] = torch.zeros(1, dtype=torch.int64)
        return state

    def _step(self, state: dict, action: torch.Tensor) -> dict:
        raw, reward, terminated, truncated, _ = self.gym_env.step(
            action.to(self._gym_action_dtype).numpy())
        terminated, truncated = bool(terminated), bool(truncated)
        obs = self._obs(raw)
        reward = torch.tensor([0.0 if reward is None else reward], dtype=torch.float32)
        nxt = {}
        if self.absorbing:  # AbsorbingState._step, on one transition
            was_absorbing = bool(absorbing_indicator(state[OBS]))
            if was_absorbing or terminated:  # real terminal -> s_a; s_a -> s_a
                obs = self._s_a.clone()
            count = state[AbsorbingState.COUNT_KEY] + 1 if was_absorbing else torch.zeros(
                1, dtype=torch.int64)
            if was_absorbing:  # the base env's post-terminal step is discarded
                reward = torch.zeros(1)
                if self.absorbing_steps is not None and int(count) >= self.absorbing_steps:
                    truncated = True
            nxt[AbsorbingState.COUNT_KEY] = count
            terminated, done = False, truncated
        else:
            done = terminated or truncated
        nxt.update({OBS: obs, "reward": reward,
                    "step_count": state["step_count"] + 1,
                    "episode_reward": state["episode_reward"] + reward,
                    "is_init": torch.zeros(1, dtype=torch.bool),
                    "done": torch.tensor([done]), "terminated": torch.tensor([terminated]),
                    "truncated": torch.tensor([truncated])})
        return nxt

    def __iter__(self):
        state = self._reset()
        keys = list(state)  # what carries over from t+1 to t: all but the reward
        carry = {}  # what the policy (or the random warm-up) wrote, kept as step_mdp keeps it
        for frame in range(self.total_frames):
            # contexts only around the step: a generator must not hold them across its yield
            with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
                if frame < self.random_frames:
                    action = self.action_spec.rand()
                    carry = {**carry, ACTION: action}
                else:
                    out = self.policy(TensorDict({**carry, **state}, []))
                    action = out.get(ACTION)
                    carry = {k: out.get(k) for k in out.keys() if k not in state and k != "next"}
                nxt = self._step(state, action)
            yield TensorDict({**state, ACTION: action, "next": TensorDict(nxt, [])}, [])
            state = self._reset() if bool(nxt["done"]) else {k: nxt[k] for k in keys}

    def update_policy_weights_(self) -> None:  # the policy is the trained module itself
        pass

    def shutdown(self) -> None:
        pass


__all__ = ["LeanStepper", "LeanUnsupported", "lean_plan"]
