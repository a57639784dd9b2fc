"""Random start states (thesis 5.3.2): after each reset, a given policy acts for a number of
steps drawn from U{1..N} (default N = 100) before the learner takes over.

In the thesis' experiments that policy is an expert trained on the *target* env with its true
reward: this uses knowledge of the target env (not its demonstrations: no expert action or
trajectory enters training, only the state where the learner starts). The hand-over state is
what ``reset()`` returns; the start policy's steps are not part of the learner's data. An
episode that ends during the start phase is reset and started again. Gymnasium's time limit
still counts the start steps, so the learner's episode is shorter by that many steps.
"""
from __future__ import annotations

from typing import Callable

import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp


class RandomStartStates(Transform):
    def __init__(self, policy: Callable[[TensorDictBase], TensorDictBase], max_steps: int = 100,
                 deterministic: bool = True, generator: torch.Generator | None = None):
        if max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        super().__init__(in_keys=[], out_keys=[])
        self.policy, self.max_steps, self.deterministic = policy, int(max_steps), deterministic
        self.generator = generator
        self.last_start_steps: int | None = None
        self._checked = False

    MAX_TRIES = 20

    def _draw(self) -> int:
        n = int(torch.randint(1, self.max_steps + 1, (1,), generator=self.generator))
        horizon = self._horizon()
        return min(n, horizon - 1) if horizon is not None else n

    def _horizon(self) -> int | None:
        """The env's time limit, when gymnasium knows it (the learner needs >= 1 step)."""
        base = getattr(self.parent, "base_env", None)
        spec = getattr(getattr(base, "env", None), "spec", None)  # GymEnv.env: the gymnasium env
        steps = getattr(spec, "max_episode_steps", None)
        return int(steps) if steps and steps > 1 else None

    def _act(self, td: TensorDictBase) -> TensorDictBase:
        mode = ExplorationType.DETERMINISTIC if self.deterministic else ExplorationType.RANDOM
        with torch.no_grad(), set_exploration_type(mode):
            td = self.policy(td)
        if not self._checked:
            expected = tuple(self.parent.action_spec.shape)
            got = tuple(td.get("action").shape)
            if got != expected:
                raise ValueError(f"the start-state policy gives actions of shape {got}; the env "
                                 f"expects {expected}")
            self._checked = True
        return td

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        if tensordict_reset.batch_dims:
            raise ValueError("RandomStartStates supports unbatched envs only")
        parent = self.parent
        td = tensordict_reset
        for _ in range(self.MAX_TRIES):
            n, ended = self._draw(), False
            for _ in range(n):
                td = parent.step(self._act(td.clone()))
                if bool(td.get(("next", "done")).any()):
                    ended = True
                    break
                td = step_mdp(td, keep_other=True, exclude_action=True)
            if not ended:
                self.last_start_steps = n
                return td.select(*tensordict_reset.keys(True, True), strict=False)
            td = parent.reset()  # the episode ended during the start phase: draw again
        raise RuntimeError(f"the start-state policy ended the episode in {self.MAX_TRIES} tries "
                           f"in a row (max_steps={self.max_steps}); lower max_steps")
