"""Reward relabeling with a learned reward, as a TorchRL transform.

- As a **replay-buffer transform** (``TensorDictReplayBuffer(..., transform=LearnedReward(r))``)
  every sampled batch is relabeled with the *current* reward module; the stored env rewards are
  never touched (the batch is shallow-copied before writing, also when the buffer returns a
  view of its storage).
- As an **env transform** (``make_env(..., transforms=[LearnedReward(r, frozen=True)])``) the env
  reward is replaced by the (frozen) learned reward; the env's own reward is kept under
  ``("next", "env_reward")`` so the true return can still be measured.

``reward_fn`` maps a transition TensorDict (``observation``, ``action``, ``("next", ...)``) to a
reward tensor of shape ``batch + (1,)``; the AIRL and DAC reward modules of
:mod:`airl_torchrl.modules.discriminators` are such functions.
"""
from __future__ import annotations

from typing import Callable

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

ENV_REWARD_KEY = "env_reward"


class LearnedReward(Transform):
    def __init__(self, reward_fn: Callable[[TensorDictBase], torch.Tensor],
                 out_key: str | tuple[str, ...] = ("next", "reward"), frozen: bool = False,
                 keep_env_reward: bool = True):
        super().__init__(in_keys=[], out_keys=[])  # writes an existing reward key
        self.reward_fn = reward_fn
        self.out_key = out_key
        self.keep_env_reward = keep_env_reward
        if frozen and isinstance(reward_fn, nn.Module):
            for p in reward_fn.parameters():
                p.requires_grad_(False)
            reward_fn.eval()

    @torch.no_grad()
    def _reward(self, transition: TensorDictBase) -> torch.Tensor:
        r = self.reward_fn(transition)
        expected = (*transition.batch_size, 1)
        if tuple(r.shape) != expected:
            raise ValueError(f"reward_fn returned shape {tuple(r.shape)}, expected {expected}")
        return r

    # replay-buffer mode -------------------------------------------------------------
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        r = self._reward(tensordict)
        # a sampled batch can be a view of the storage: write into a (shallow) copy
        out = tensordict.copy()
        if isinstance(self.out_key, tuple) and len(self.out_key) > 1:
            out.set(self.out_key[0], out.get(self.out_key[0]).copy())
        out.set(self.out_key, r)
        return out

    # env mode -----------------------------------------------------------------------
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        transition = tensordict.exclude("next").copy()
        transition.set("next", next_tensordict)
        r = self._reward(transition)
        key = self._env_key()
        if self.keep_env_reward:
            next_tensordict.set(ENV_REWARD_KEY, next_tensordict.get("reward").clone())
        next_tensordict.set(key, r.to(next_tensordict.get("reward").dtype))
        return next_tensordict

    def _env_key(self) -> str:
        """The step's key the learned reward goes to (under ``"next"``)."""
        return self.out_key[-1] if isinstance(self.out_key, tuple) else self.out_key

    def _added_keys(self) -> list[str]:
        """Keys env mode adds beside the env's reward: its copy, and a learned reward written
        under another name than ``reward`` (which is then left as the env's)."""
        return ([ENV_REWARD_KEY] if self.keep_env_reward else []) + (
            [self._env_key()] if self._env_key() != "reward" else [])

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for key in self._added_keys():
            observation_spec[key] = Unbounded(shape=(*observation_spec.shape, 1),
                                              device=observation_spec.device)
        return observation_spec

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        for key in self._added_keys():
            tensordict_reset.set(key, torch.zeros(*tensordict_reset.batch_size, 1,
                                                  device=tensordict_reset.device))
        return tensordict_reset


__all__ = ["LearnedReward", "ENV_REWARD_KEY"]
