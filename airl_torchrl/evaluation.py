"""The one evaluation routine: deterministic-action episodes, true return, optional extra
returns (e.g. under a learned reward) and optionally the critic's error against Monte-Carlo
returns (chapter 4: is a critic's estimate lower-variance?)."""
from __future__ import annotations

import math
from typing import Callable, Mapping

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type


@torch.no_grad()
def evaluate(env: EnvBase, policy: Callable, episodes: int = 10, max_steps: int | None = None,
             deterministic: bool = True,
             extra_rewards: Mapping[str, Callable[[TensorDictBase], torch.Tensor]] | None = None,
             critic: Callable[[TensorDictBase], torch.Tensor] | None = None, gamma: float = 0.99,
             ) -> dict[str, float]:
    """Run ``episodes`` episodes and return mean/std of the env return, mean length, and for each
    ``extra_rewards[name](rollout) -> per-step reward`` the mean return under that reward.

    With ``critic(rollout) -> Q(s_t, a_t)`` also the critic's error against the discounted
    Monte-Carlo return G_t of the same episode (:func:`critic_vs_monte_carlo`)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    require_one_env(env, "evaluate")
    max_steps = max_steps or 100_000
    returns, lengths = [], []
    extra: dict[str, list[float]] = {k: [] for k in (extra_rewards or {})}
    q_minus_g, q0, g0 = [], [], []
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    with set_exploration_type(mode):
        for _ in range(episodes):
            rollout = env.rollout(max_steps, policy, break_when_any_done=True)
            returns.append(float(rollout["next", "reward"].sum()))
            lengths.append(int(rollout.shape[-1]))
            for name, fn in (extra_rewards or {}).items():
                extra[name].append(float(fn(rollout).sum()))
            if critic is not None:
                q, g, valid = critic_vs_monte_carlo(rollout, critic, gamma)
                q_minus_g.append((q - g)[valid])
                if valid[0]:  # G_0 is trustworthy
                    q0.append(float(q[0]))
                    g0.append(float(g[0]))
    r = torch.tensor(returns)
    out = {"return": float(r.mean()), "return_std": float(r.std(unbiased=False)),
           "length": float(sum(lengths) / len(lengths))}
    for name, vals in extra.items():
        out[f"return_{name}"] = float(sum(vals) / len(vals))
    if critic is not None:
        err = torch.cat(q_minus_g)
        out.update(critic_bias=float(err.mean()) if err.numel() else float("nan"),
                   critic_error_std=float(err.std(unbiased=False)) if err.numel() else float("nan"),
                   critic_q0=sum(q0) / len(q0) if q0 else float("nan"),
                   mc_return0=sum(g0) / len(g0) if g0 else float("nan"))
    return out


def require_one_env(env: EnvBase, what: str) -> None:
    """Raise unless ``env`` is one env: episodes are counted, summed and cut one at a time."""
    if env.batch_size:
        raise ValueError(f"{what} runs one env's episodes; this env is batched "
                         f"(batch size {tuple(env.batch_size)}): give it make_env(env_id), "
                         f"without num_envs")


@torch.no_grad()
def critic_vs_monte_carlo(rollout: TensorDictBase, critic: Callable, gamma: float):
    """Q(s_t, a_t), the discounted return-to-go G_t of one episode, and which t have a trustworthy
    G_t: all of them when the episode terminated; when it was truncated only those at least
    ``log(0.01)/log(gamma)`` steps before the end (the missing tail weighs < 1% there)."""
    if not 0 <= gamma < 1:
        raise ValueError(f"gamma must be in [0, 1), got {gamma}")
    r = rollout["next", "reward"].reshape(-1).double()
    g = torch.empty_like(r)
    acc = 0.0
    for t in range(r.numel() - 1, -1, -1):
        acc = float(r[t]) + gamma * acc
        g[t] = acc
    q = critic(rollout).reshape(-1).double()
    valid = torch.ones_like(g, dtype=torch.bool)
    if not bool(rollout["next", "terminated"].reshape(-1)[-1]):
        horizon = math.ceil(math.log(0.01) / math.log(gamma)) if gamma > 0 else 0
        if horizon:
            valid[max(r.numel() - horizon, 0):] = False
    return q, g, valid
