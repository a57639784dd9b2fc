"""Environments: the one factory every recipe uses, and AIRL's transfer environments.

Importing this module registers ``PointMazeLeft-v0``, ``PointMazeRight-v0``, ``CustomAnt-v0`` and
``DisabledAnt-v0`` with gymnasium.
"""
from __future__ import annotations

import copy
import functools
from typing import Callable, Sequence

import gymnasium as gym
import torch
from torchrl.envs import (
    Compose,
    DoubleToFloat,
    EnvBase,
    GymEnv,
    InitTracker,
    ParallelEnv,
    RewardSum,
    SerialEnv,
    StepCounter,
    Transform,
    TransformedEnv,
)

# The thesis used the -v2 MuJoCo tasks of gym; current gymnasium ships -v5 (same robots, fixed
# bugs in contact forces and observation), which is what we use.
MUJOCO_TASKS = ("Hopper-v5", "Walker2d-v5", "HalfCheetah-v5", "Ant-v5")
QUICK_TASKS = ("Pendulum-v1", "InvertedPendulum-v5")
AIRL_TASKS = ("PointMazeLeft-v0", "PointMazeRight-v0", "CustomAnt-v0", "DisabledAnt-v0")
KNOWN_ENVS = MUJOCO_TASKS + QUICK_TASKS + AIRL_TASKS


class UnknownEnvError(ValueError):
    pass


def register_airl_envs() -> None:
    """Register AIRL's transfer environments with gymnasium (idempotent)."""
    specs = {
        "PointMazeLeft-v0": ("airl_torchrl.envs.point_maze:PointMazeEnv", {"direction": "left"}, 100),
        "PointMazeRight-v0": ("airl_torchrl.envs.point_maze:PointMazeEnv", {"direction": "right"}, 100),
        "CustomAnt-v0": ("airl_torchrl.envs.custom_ant:CustomAntEnv", {"disabled": False}, 500),
        "DisabledAnt-v0": ("airl_torchrl.envs.custom_ant:CustomAntEnv", {"disabled": True}, 500),
    }
    for env_id, (entry_point, kwargs, horizon) in specs.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point=entry_point, kwargs=kwargs, max_episode_steps=horizon)


register_airl_envs()


def check_env_id(env_id: str) -> None:
    if env_id not in gym.registry:
        raise UnknownEnvError(
            f"unknown env id {env_id!r}; known environments: {', '.join(KNOWN_ENVS)} "
            "(any id registered with gymnasium also works)"
        )


BATCHED = ("serial", "parallel")
Transforms = Sequence[Transform] | Callable[[int], Sequence[Transform]]


def make_env(
    env_id: str,
    seed: int | None = None,
    device: str | torch.device = "cpu",
    transforms: Transforms = (),
    num_envs: int = 1,
    batched: str = "serial",
    **gym_kwargs,
) -> EnvBase:
    """Build a TorchRL env: float32 observations, step counting, episode-return tracking
    (``episode_reward``) and init tracking (``is_init``). Time limits are truncations.

    ``transforms`` (e.g. ``AbsorbingState``, ``LearnedReward``) come right after the float
    conversion, so step counting and ``episode_reward`` see what they produce.

    ``num_envs > 1``: a TorchRL batched env (``SerialEnv``, or ``ParallelEnv`` with
    ``batched="parallel"``: one worker process each) of ``num_envs`` such envs, each with its
    own transforms (an env resets on its own when its episode ends): ``transforms`` is then
    either a callable ``i -> transforms of env i`` or a sequence, deep-copied for each env.
    With ``seed`` the envs are seeded ``seed``, ``seed + 1``, ... Close a batched env
    (``env.close()``) to stop its workers.
    """
    check_env_id(env_id)
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"env.num_envs must be a positive integer, got {num_envs!r}")
    if batched not in BATCHED:
        raise ValueError(f"env.batched must be one of {BATCHED}, got {batched!r}")
    if num_envs == 1:
        if callable(transforms):
            transforms = transforms(0)
        base: EnvBase = GymEnv(env_id, device=device, **gym_kwargs)
        env = TransformedEnv(
            base,
            Compose(DoubleToFloat(), *transforms, StepCounter(), RewardSum(), InitTracker()),
        )
    else:
        # the transforms are made when a worker makes its env (a batched env may make its
        # envs more than once: to read their specs, then to run them)
        per_env = transforms if callable(transforms) else _copies(list(transforms))
        makers = [functools.partial(make_env, env_id, device=device,
                                    transforms=functools.partial(_env_i, per_env, i), **gym_kwargs)
                  for i in range(num_envs)]
        cls = ParallelEnv if batched == "parallel" else SerialEnv
        env = cls(num_envs, makers, device=device)
    if seed is not None:
        env.set_seed(int(seed))
    return env


def _copies(transforms: list[Transform]) -> Callable[[int], list[Transform]]:
    return lambda i: copy.deepcopy(transforms)


def _env_i(per_env: Callable[[int], Sequence[Transform]], i: int, _: int) -> list[Transform]:
    """Env ``i``'s transforms (``make_env`` with one env calls its factory with 0)."""
    return list(per_env(i))


def _gym_env(env: EnvBase):
    """The gymnasium env under a one-env TorchRL env (GymEnv, maybe transformed); else None."""
    base = env.base_env if isinstance(env, TransformedEnv) else env
    return base.env.unwrapped if isinstance(base, GymEnv) else None


def _transform_generators(env: EnvBase) -> list[torch.Generator]:
    """The torch generators of a one-env env's transforms (``DemoStartStates``,
    ``RandomStartStates``: their ``generator``), outermost env first, in transform order."""
    found = []
    while isinstance(env, TransformedEnv):
        transforms = env.transform if isinstance(env.transform, Compose) else [env.transform]
        for t in transforms:
            generator = getattr(t, "generator", None)
            if isinstance(generator, torch.Generator):
                found.append(generator)
        env = env.base_env
    return found


def env_rng_state(env: EnvBase) -> dict | None:
    """The state of every generator a one-env gymnasium env draws from: the gymnasium env's
    ``np_random`` (its start states) and its transforms' torch generators, for a checkpoint;
    None for a batched env (its workers' generators are theirs) or an env that is not
    gymnasium's."""
    gym_env = _gym_env(env)
    if gym_env is None:
        return None
    return {"np_random": gym_env.np_random.bit_generator.state,
            "transforms": [g.get_state() for g in _transform_generators(env)]}


def set_env_rng_state(env: EnvBase, state: dict) -> None:
    """Put back :func:`env_rng_state`'s generator states (an env of the same transforms)."""
    gym_env = _gym_env(env)
    generators = _transform_generators(env)
    saved = state["transforms"]
    if not saved:  # recorded before its transforms had generators (random starts before
        generators = []  # c63e05d drew from the global stream): those start from their seed
    if gym_env is None or len(generators) != len(saved):
        raise ValueError(f"{type(env).__name__} does not have the generators of this state")
    gym_env.np_random.bit_generator.state = state["np_random"]
    for generator, generator_state in zip(generators, saved):
        generator.set_state(generator_state)


def env_shapes(env: EnvBase) -> dict:
    """Observation and action shapes of one env of a TorchRL env, batched or not (for dataset
    and artifact checks): a batched env's batch dimensions are left out."""
    nb = env.batch_dims
    return {
        "observation": tuple(env.observation_spec["observation"].shape[nb:]),
        "action": tuple(env.action_spec.shape[nb:]),
    }


__all__ = ["make_env", "env_shapes", "env_rng_state", "set_env_rng_state",
           "register_airl_envs", "check_env_id", "KNOWN_ENVS", "BATCHED",
           "UnknownEnvError", "MUJOCO_TASKS", "AIRL_TASKS", "QUICK_TASKS"]
