"""AIRL's shifting point maze (Fu et al. 2018, justinjfu/inverse_rl ``PointMazeEnv``).

A point particle on two slide joints must reach the goal at (0.3, 0.5) from (0.3, 0, 0) around a
barrier at y = 0.3. ``PointMazeLeft-v0`` (imitation) has the barrier over x in [-0.1, 0.4], so the
opening is on the +x side; ``PointMazeRight-v0`` (transfer) has it over x in [0.2, 0.6], opening on
the -x side. The MJCF files ship in ``airl_torchrl/envs/assets``.
"""
from __future__ import annotations

import os

import numpy as np
from gymnasium import spaces, utils
from gymnasium.envs.mujoco import MujocoEnv

ASSETS = os.path.join(os.path.dirname(__file__), "assets")
GOAL = np.array([0.3, 0.5, 0.0])
CTRL_COST = 1e-3


class PointMazeEnv(MujocoEnv, utils.EzPickle):
    """Observation: particle position (x, y, z). Reward, computed before the physics step:
    r = -||particle - goal|| - 0.001 ||a||^2. Episodes end by the 100-step time limit only
    (truncation, set at registration); reaching the goal does not terminate."""

    metadata = {"render_modes": ["human", "rgb_array", "depth_array"], "render_fps": 20}

    def __init__(self, direction: str = "left", frame_skip: int = 5, **kwargs):
        if direction not in ("left", "right"):
            raise ValueError(f"direction must be 'left' or 'right', got {direction!r}")
        utils.EzPickle.__init__(self, direction, frame_skip, **kwargs)
        self.direction = direction
        observation_space = spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float64)
        MujocoEnv.__init__(
            self,
            os.path.join(ASSETS, f"point_maze_{direction}.xml"),
            frame_skip,
            observation_space=observation_space,
            default_camera_config={"distance": 1.5, "lookat": np.array([0.25, 0.25, 0.0]),
                                   "elevation": -90.0},
            **kwargs,
        )

    def _get_obs(self) -> np.ndarray:
        return self.data.body("particle").xpos.copy()

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        reward_dist = -float(np.linalg.norm(self._get_obs() - GOAL))
        reward_ctrl = -float(np.square(action).sum())
        reward = reward_dist + CTRL_COST * reward_ctrl
        self.do_simulation(action, self.frame_skip)
        if self.render_mode == "human":
            self.render()
        info = {"reward_dist": reward_dist, "reward_ctrl": reward_ctrl}
        return self._get_obs(), reward, False, False, info

    def reset_to_observation(self, obs) -> np.ndarray:
        """Put the particle at the position ``obs`` holds (velocity as after ``reset``: the
        observation has none); returns the new observation."""
        xy = np.asarray(obs, dtype=np.float64)[:2] - self.model.body("particle").pos[:2]
        qvel = self.init_qvel + self.np_random.uniform(low=-0.01, high=0.01, size=self.model.nv)
        self.set_state(xy, qvel)
        return self._get_obs()

    def reset_model(self) -> np.ndarray:
        qvel = self.init_qvel + self.np_random.uniform(low=-0.01, high=0.01, size=self.model.nv)
        self.set_state(self.init_qpos, qvel)
        return self._get_obs()
