"""Reset to demonstration states: with probability ``prob`` a training episode starts from a
state drawn uniformly from the expert's demonstrations instead of the env's start.

A standard exploration aid of imitation learning (e.g. Nair et al. 2018, Salimans & Chen
2018): the generator visits the expert's whole path from the first episodes, so a learned
reward is fitted there too, not only where a stuck policy goes. It needs the simulator to
be set to an observed state (``set_state_from_observation``) and uses nothing but the
demonstrations' observations. Evaluation envs keep the env's own start. Gymnasium's time limit
counts from the reset, so an episode keeps its length. The draws come from ``generator``
(the recipes seed it from the run's seed); a resumed run draws them afresh, so it is not
bit-identical to an uninterrupted one.
"""
from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform


def set_state_from_observation(gym_env, obs) -> np.ndarray:
    """Set a gymnasium env's simulator to the state ``obs`` describes; return its observation.

    Envs that define ``reset_to_observation(obs)`` (our point mazes) do it themselves. Gymnasium's
    MuJoCo locomotion tasks that drop the root's x (or x, y) from the observation (Hopper,
    Walker2d, HalfCheetah: obs = (qpos[k:], qvel)) get those dropped coordinates from the reset.
    """
    env = gym_env.unwrapped
    obs = np.asarray(obs, dtype=np.float64)
    if hasattr(env, "reset_to_observation"):
        return env.reset_to_observation(obs)
    model = getattr(env, "model", None)
    if model is not None and getattr(env, "_exclude_current_positions_from_observation", False):
        nq, nv = model.nq, model.nv
        k = nq + nv - obs.shape[-1]  # root coordinates the observation leaves out
        if k in (1, 2):
            qpos = np.concatenate([env.data.qpos[:k], obs[: nq - k]])
            env.set_state(qpos, obs[nq - k:])
            return env._get_obs()
    raise NotImplementedError(
        f"cannot set {type(env).__name__} to an observed state: it needs a "
        "reset_to_observation(obs) method, or an observation of (qpos without the root's "
        "x / x, y, qvel)")


class DemoStartStates(Transform):
    """On reset, with probability ``prob``, move the env to one of ``states`` (raw observations,
    shape [N, obs_dim]). Place it first in the env's transforms (before ``AbsorbingState``)."""

    def __init__(self, states: torch.Tensor, prob: float = 1.0, obs_key: str = "observation",
                 generator: torch.Generator | None = None):
        if not 0.0 <= prob <= 1.0:
            raise ValueError(f"prob must be in [0, 1], got {prob}")
        if states.ndim != 2 or len(states) == 0:
            raise ValueError(f"states must be a non-empty [N, obs_dim] tensor, got shape "
                             f"{tuple(states.shape)}")
        super().__init__(in_keys=[], out_keys=[])
        self.states, self.prob, self.obs_key = states.detach().cpu(), float(prob), obs_key
        self.generator = generator
        self.last_start: int | None = None  # the demonstration state of the last reset (None: env's)

    def _gym_env(self):
        base = getattr(self.parent, "base_env", None)
        env = getattr(base, "env", None)  # GymEnv.env: the gymnasium env it wraps
        if env is None:
            raise TypeError("DemoStartStates needs a TorchRL GymEnv underneath")
        return env

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        if tensordict_reset.batch_dims:
            raise ValueError("DemoStartStates supports unbatched envs only")
        obs = tensordict_reset.get(self.obs_key)
        if self.states.shape[-1] != obs.shape[-1]:
            raise ValueError(f"demonstration states have {self.states.shape[-1]} entries, the "
                             f"env's {self.obs_key!r} has {obs.shape[-1]}")
        self.last_start = None
        if float(torch.rand((), generator=self.generator)) < self.prob:
            i = int(torch.randint(len(self.states), (), generator=self.generator))
            new = set_state_from_observation(self._gym_env(), self.states[i].numpy())
            tensordict_reset.set(self.obs_key, torch.as_tensor(new, dtype=obs.dtype, device=obs.device))
            self.last_start = i
        return tensordict_reset
