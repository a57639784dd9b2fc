"""DAC's absorbing states (thesis 3.1.1; Kostrikov et al. 2019) as a TorchRL env transform and
as a function for demonstration datasets.

Observations carry one extra indicator entry (0 for real states). When an episode *terminates*
(not when it is truncated) the transition leads to the absorbing state s_a (zeros, indicator 1)
and is not marked terminal, so critics bootstrap through it; then ``absorbing_steps``
absorbing -> absorbing transitions follow (reward 0 from the env; a learned reward replaces it),
and the last of them ends the episode by truncation. With ``absorbing_steps=None`` the episode
stays in s_a until the env's own time limit. The learned reward of s_a is thus what the agent
gets for ending: R_T = r(s_T, a_T) + sum_t gamma^t r(s_a, .).

DAC stores one transition into s_a and one s_a -> s_a transition per terminated episode, which
is ``absorbing_steps=1`` (the default). On a batched env each env goes through this on its own;
a partial reset leaves the envs that are not reset as they are (TorchRL keeps them). Policies
step from s_a too; the discriminators mask the action of absorbing states to zero, so whatever
action is taken there does not matter.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs import Compose, Transform


def absorbing_indicator(obs: torch.Tensor) -> torch.Tensor:
    """Boolean mask (shape ``obs.shape[:-1] + (1,)``) of absorbing observations."""
    return obs[..., -1:] > 0.5


def has_absorbing_state(env) -> bool:
    """Whether ``env`` (a TransformedEnv, possibly nested) appends the absorbing indicator."""
    while env is not None:
        transform = getattr(env, "transform", None)
        if transform is not None and any(isinstance(t, AbsorbingState) for t in
                                         (transform if isinstance(transform, Compose) else [transform])):
            return True
        env = getattr(env, "base_env", None)
    return False


def _with_indicator(obs: torch.Tensor, value: float | torch.Tensor = 0.0) -> torch.Tensor:
    ind = torch.as_tensor(value, dtype=obs.dtype, device=obs.device).expand(*obs.shape[:-1], 1)
    return torch.cat([obs, ind], -1)


class AbsorbingState(Transform):
    """Env transform adding DAC's absorbing state. See the module docstring."""

    COUNT_KEY = "absorbing_count"

    def __init__(self, obs_key: str = "observation", absorbing_steps: int | None = 1):
        if absorbing_steps is not None and absorbing_steps < 1:
            raise ValueError(f"absorbing_steps must be >= 1 or None, got {absorbing_steps}")
        super().__init__(in_keys=[obs_key], out_keys=[obs_key])
        self.obs_key = obs_key
        self.absorbing_steps = absorbing_steps

    # ------------------------------------------------------------------ specs
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        spec = observation_spec[self.obs_key]
        shape = (*spec.shape[:-1], spec.shape[-1] + 1)
        observation_spec[self.obs_key] = Unbounded(shape=shape, dtype=spec.dtype, device=spec.device)
        observation_spec[self.COUNT_KEY] = Unbounded(shape=(*observation_spec.shape, 1),
                                                     dtype=torch.int64, device=spec.device)
        return observation_spec

    # ------------------------------------------------------------------ env hooks
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        # (a partial reset of a batched env: TorchRL keeps the envs not reset as they were)
        obs = tensordict_reset.get(self.obs_key)
        tensordict_reset.set(self.obs_key, _with_indicator(obs, 0.0))
        tensordict_reset.set(self.COUNT_KEY, torch.zeros(*obs.shape[:-1], 1, dtype=torch.int64,
                                                         device=obs.device))
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        was_absorbing = absorbing_indicator(tensordict.get(self.obs_key))
        count = tensordict.get(self.COUNT_KEY)
        terminated = next_tensordict.get("terminated")
        truncated = next_tensordict.get("truncated", torch.zeros_like(terminated))
        obs = next_tensordict.get(self.obs_key)
        to_absorbing = was_absorbing | terminated  # real terminal -> s_a; s_a -> s_a
        absorbing_obs = torch.zeros_like(_with_indicator(obs))
        absorbing_obs[..., -1] = 1.0
        new_obs = torch.where(to_absorbing, absorbing_obs, _with_indicator(obs, 0.0))
        new_count = torch.where(was_absorbing, count + 1, torch.zeros_like(count))
        if self.absorbing_steps is not None:
            truncated = truncated | (was_absorbing & (new_count >= self.absorbing_steps))
        # from s_a the env gives no reward of its own; the base env's (post-terminal) step is
        # discarded entirely
        reward = next_tensordict.get("reward")
        next_tensordict.set("reward", torch.where(was_absorbing, torch.zeros_like(reward), reward))
        next_tensordict.set(self.obs_key, new_obs)
        next_tensordict.set(self.COUNT_KEY, new_count)
        next_tensordict.set("terminated", torch.zeros_like(terminated))
        next_tensordict.set("truncated", truncated)
        next_tensordict.set("done", truncated.clone())
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:  # pragma: no cover
        raise RuntimeError("AbsorbingState is an env transform; wrap datasets with "
                           "airl_torchrl.transforms.wrap_absorbing_demonstrations")


def wrap_absorbing_demonstrations(data: TensorDictBase, subsample: int = 1,
                                  obs_key: str = "observation") -> TensorDictBase:
    """Apply the absorbing-state wrapping to a TED dataset (as :class:`AbsorbingState` does to
    an env): add the indicator, redirect terminal transitions to s_a (not terminal), and add one
    s_a -> s_a transition (zero action) per terminal transition. Adds a ``weight`` entry:
    1 for ordinary transitions and 1/``subsample`` for the absorbing ones (DAC weights expert
    absorbing transitions by the inverse subsampling rate, since they are never subsampled)."""
    if "weight" in data.keys():
        raise ValueError("data looks already wrapped (it has a 'weight' entry)")
    data = data.clone()
    term = data["next", "terminated"].reshape(-1).bool()
    obs, next_obs = data[obs_key], data["next", obs_key]
    absorbing = torch.zeros_like(_with_indicator(obs))
    absorbing[..., -1] = 1.0
    data[obs_key] = _with_indicator(obs, 0.0)
    data["next", obs_key] = torch.where(term[:, None], absorbing, _with_indicator(next_obs, 0.0))
    w = torch.ones(data.shape[0], 1, dtype=obs.dtype, device=obs.device)
    w[term] = 1.0 / subsample
    data["weight"] = w
    data["next", "terminated"] = torch.zeros_like(data["next", "terminated"])
    data["next", "done"] = data["next", "truncated"].clone()
    if term.any():
        extra = data[term].clone()
        extra[obs_key] = absorbing[term].clone()
        extra["next", obs_key] = absorbing[term].clone()
        extra["action"] = torch.zeros_like(extra["action"])
        extra["next", "reward"] = torch.zeros_like(extra["next", "reward"])
        extra["next", "truncated"] = torch.ones_like(extra["next", "truncated"])
        extra["next", "done"] = torch.ones_like(extra["next", "done"])
        if "step" in extra.keys():
            extra["step"] = extra["step"] + 1
        data = torch.cat([data, extra], 0)
        # keep each episode's transitions together, in time order
        if "episode" in data.keys() and "step" in data.keys():
            order = torch.argsort(data["episode"] * (data["step"].max() + 2) + data["step"])
            data = data[order]
    return data
