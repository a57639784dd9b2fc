"""The one training loop of the project.

Collect with a TorchRL :class:`~torchrl.collectors.Collector` (random actions during warm-up;
a batched env gives ``frames_per_batch`` transitions from all its envs at once), store in a
TorchRL replay buffer, and run the *update phases*: callables that sample and update
(SAC's update by default; AIRL/DAC put a discriminator phase before it). Two schedules:

- ``step``: after each env step, every phase runs ``utd_ratio`` times (DAC's per-step schedule);
- ``episode``: after each episode of T steps, phase 1 runs T times, then phase 2 T times, ...
  (Algorithm 1 of the thesis).

Evaluates every ``eval_every`` env steps, checkpoints, logs (the run folder's CSV/JSON files and
any TorchRL logger: ``logger=WandbLogger(...)``), shows progress.
"""
from __future__ import annotations

import math
import os
import random
import shutil
import sys
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import TensorDictReplayBuffer
from torchrl.envs import EnvBase
from tqdm.auto import tqdm

from airl_torchrl.agents import OffPolicyAgent
from airl_torchrl.data.replay import make_replay_buffer
from airl_torchrl.evaluation import evaluate, require_one_env
from airl_torchrl.guard import DivergenceError
from airl_torchrl.io import load_latest_checkpoint, save_checkpoint
from airl_torchrl.logger import RunLogger
from airl_torchrl.transforms.absorbing import AbsorbingState

ABSORBING_COUNT = AbsorbingState.COUNT_KEY

SCHEDULES = ("step", "episode")


@dataclass
class TrainerConfig:
    total_steps: int = 1_000_000
    warmup_steps: int = 10_000
    batch_size: int = 256
    buffer_size: int = 1_000_000
    utd_ratio: float = 1.0
    schedule: str = "step"
    eval_every: int = 5_000
    eval_episodes: int = 10
    checkpoint_every: int | None = None  # None: with each evaluation
    log_every: int = 1_000
    # transitions per collector batch (None: one per env, i.e. env.num_envs); updates follow
    # each batch, utd_ratio per transition
    frames_per_batch: int | None = None
    progress: bool = True
    save_buffer: bool = True  # checkpoints carry the replay buffer, so a run can resume
    eval_critic: bool = False  # also log the critic's error against Monte-Carlo returns

    def __post_init__(self):
        for name in ("total_steps", "batch_size", "buffer_size", "eval_every", "eval_episodes",
                     "log_every"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v > 0):
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps must be >= 0, got {self.warmup_steps}")
        if self.buffer_size < self.batch_size:  # updates wait for a full batch: none would run
            raise ValueError(f"buffer_size ({self.buffer_size}) must be at least batch_size "
                             f"({self.batch_size}): no update could ever sample a batch")
        if self.warmup_steps > self.total_steps:
            warnings.warn(f"trainer.warmup_steps ({self.warmup_steps}) > trainer.total_steps "
                          f"({self.total_steps}): the run takes random steps only, no update")
        if not self.utd_ratio > 0:
            raise ValueError(f"utd_ratio must be positive, got {self.utd_ratio}")
        if self.frames_per_batch is not None and not (isinstance(self.frames_per_batch, int)
                                                      and self.frames_per_batch > 0):
            raise ValueError(f"frames_per_batch must be null or a positive integer, "
                             f"got {self.frames_per_batch!r}")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"schedule must be one of {SCHEDULES}, got {self.schedule!r}")
        if self.checkpoint_every is not None and self.checkpoint_every <= 0:
            raise ValueError(f"checkpoint_every must be positive, got {self.checkpoint_every}")


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def rng_state() -> dict:
    """Every generator a run draws from: torch's CPU one, numpy's, Python's, and the CUDA ones
    where CUDA is in use (a run on a GPU samples batches and noise there)."""
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(),
             "random": random.getstate()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["torch_cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    """Restore :func:`rng_state`'s generators (CUDA's where both the state and a GPU have them;
    a checkpoint from a run on more GPUs restores the ones this machine has)."""
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["random"])
    if state.get("torch_cuda") and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["torch_cuda"][:torch.cuda.device_count()])


Phase = Callable[[], "TensorDictBase | None"]  # None: the phase did nothing this call


class Trainer:
    def __init__(self, cfg: TrainerConfig, env: EnvBase, eval_env: EnvBase,
                 agent: OffPolicyAgent, run_dir: str | Path, logger=None,
                 replay_buffer: TensorDictReplayBuffer | None = None,
                 phases: Sequence[tuple[str, Phase]] | None = None,
                 extra_eval_rewards: Mapping[str, Callable] | None = None,
                 extra_state: Mapping[str, object] | None = None,
                 checkpoint_meta: Mapping | None = None):
        algorithm = agent.config.algorithm if agent.config is not None else None
        if cfg.eval_critic and algorithm not in ("td3", "ddpg"):
            # SAC's soft Q includes the entropy bonus of its stochastic policy: it is not the
            # return of the deterministic evaluation policy
            raise ValueError("eval_critic compares a deterministic policy's critic with its "
                             f"Monte-Carlo return: TD3 or DDPG only, got {algorithm!r}")
        require_one_env(eval_env, "the trainer's evaluation")
        self.cfg = cfg
        self.env, self.eval_env, self.agent = env, eval_env, agent
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        # a TorchRL Logger (WandbLogger, CSVLogger, ...) gets every metric; the run folder's
        # own eval.csv and metrics.jsonl are written beside it
        if logger is not None and not isinstance(logger, RunLogger):
            logger = RunLogger(self.run_dir, loggers=[logger])
        self.logger = logger
        self.replay_buffer = (replay_buffer if replay_buffer is not None  # an empty buffer is falsy
                              else make_replay_buffer(cfg.buffer_size, cfg.batch_size))
        self.phases = list(phases) if phases is not None else [
            ("agent", lambda: agent.update(self.replay_buffer.sample()))]
        self.extra_eval_rewards = extra_eval_rewards
        self.extra_state = dict(extra_state or {})
        n_envs = env.batch_size.numel()  # 1 for an unbatched env
        self.frames_per_batch = cfg.frames_per_batch or n_envs
        if self.frames_per_batch % n_envs:
            raise ValueError(f"trainer.frames_per_batch ({cfg.frames_per_batch}) must be a "
                             f"multiple of the number of envs ({n_envs})")
        self.checkpoint_meta = dict(checkpoint_meta or {})
        self.env_steps = 0
        self.episodes = 0
        self.eval_history: list[dict] = []
        self._last_losses: dict[str, TensorDictBase] = {}
        self._pending_utd = 0.0
        self.steps_per_second = float("nan")
        self._last_buffer_dir: str | None = None

    def progress_note(self) -> str:
        """'N env steps, X steps/s' for the end-of-run line (a resumed, already complete run
        took no new steps: it says so instead of nan)."""
        if math.isnan(self.steps_per_second):
            return f"{self.env_steps} env steps, already complete"
        return f"{self.env_steps} env steps, {self.steps_per_second:.0f} steps/s"

    # ------------------------------------------------------------------ updates
    def _run_phases(self, n_updates: int) -> None:
        if self.cfg.schedule == "step":
            for _ in range(n_updates):
                for name, phase in self.phases:
                    self._record(name, phase())
        else:  # Algorithm 1: each phase as a block of n_updates
            for name, phase in self.phases:
                for _ in range(n_updates):
                    self._record(name, phase())

    def _record(self, name: str, losses: TensorDictBase | None) -> None:
        # a phase that did nothing (a frozen discriminator) returns None: log nothing stale
        if losses is None:
            self._last_losses.pop(name, None)
        else:
            self._last_losses[name] = losses

    def _updates_due(self, data: TensorDictBase) -> int:
        cfg = self.cfg
        ready = (self.env_steps >= cfg.warmup_steps
                 and len(self.replay_buffer) >= cfg.batch_size)
        if cfg.schedule == "step":
            n = data.numel()
        else:
            done = data["next", "done"].reshape(-1)
            if not done.any():
                return 0
            n = data["next", "step_count"].reshape(-1)[done]
            if ("next", ABSORBING_COUNT) in data.keys(True):  # T env steps, not T + the s_a steps
                n = n - data["next", ABSORBING_COUNT].reshape(-1)[done]
            n = int(n.sum())
        if not ready:
            return 0
        self._pending_utd += n * cfg.utd_ratio
        k = int(math.floor(self._pending_utd))
        self._pending_utd -= k
        return k

    # ------------------------------------------------------------------ eval / ckpt
    def evaluate(self) -> dict:
        critic = self.agent.critic_estimate if self.cfg.eval_critic else None
        gamma = self.agent.config.gamma if self.agent.config is not None else 0.99
        metrics = evaluate(self.eval_env, self.agent.policy_eval, self.cfg.eval_episodes,
                           extra_rewards=self.extra_eval_rewards, critic=critic, gamma=gamma)
        metrics["episodes"] = self.episodes
        self.eval_history.append({"step": self.env_steps, **metrics})
        if self.logger is not None:
            self.logger.log_eval(metrics, self.env_steps)
        return metrics

    def checkpoint_state(self) -> dict:
        state = {"agent": self.agent.state_dict_full(), "env_steps": self.env_steps,
                 "episodes": self.episodes, "eval_history": self.eval_history,
                 "pending_utd": self._pending_utd, "trainer_config": asdict(self.cfg),
                 "rng": rng_state(),
                 **self.checkpoint_meta}
        for name, obj in self.extra_state.items():
            state[name] = obj.state_dict()
        return state

    def save(self, name: str = "checkpoint.pt") -> Path:
        """Checkpoint everything a resumed run needs; the replay buffer goes beside it in
        ``buffer_<env_steps>/`` (kept while a checkpoint or its ``.prev`` refers to it)."""
        path = self.run_dir / name
        state = self.checkpoint_state()
        if self.cfg.save_buffer:
            buf = self.run_dir / f"buffer_{self.env_steps}"
            tmp = self.run_dir / f".buffer_{self.env_steps}.tmp"
            shutil.rmtree(tmp, ignore_errors=True)
            self.replay_buffer.dumps(tmp)
            shutil.rmtree(buf, ignore_errors=True)
            os.replace(tmp, buf)
            state["buffer_dir"] = buf.name
        save_checkpoint(path, state)
        # keep the buffers of this checkpoint and of the previous one (checkpoint.pt.prev)
        keep = {state.get("buffer_dir"), self._last_buffer_dir}
        for old in self.run_dir.glob("buffer_*"):
            if old.name not in keep:
                shutil.rmtree(old, ignore_errors=True)
        self._last_buffer_dir = state.get("buffer_dir")
        return path

    def _save_last_good(self, err: DivergenceError) -> str:
        if err.state_is_good:  # the bad step was not applied: the current state is good
            return str(self.save("checkpoint_last_good.pt"))
        good = self.run_dir / "checkpoint.pt"
        return str(good) if good.exists() else "none (diverged before the first checkpoint)"

    def resume(self, name: str = "checkpoint.pt") -> bool:
        """Continue from the last good checkpoint in the run folder (falling back to the previous
        one if the last is corrupt); logs after it are dropped, so the evaluation log has no gap
        and no duplicate. Returns False when there is no checkpoint to resume from."""
        path = self.run_dir / name
        if not path.exists() and not path.with_name(name + ".prev").exists():
            return False
        state, used = load_latest_checkpoint(path)
        self.agent.load_state_dict_full(state["agent"])
        for key, obj in self.extra_state.items():
            obj.load_state_dict(state[key])
        self.env_steps, self.episodes = int(state["env_steps"]), int(state["episodes"])
        self.eval_history = list(state["eval_history"])
        self._pending_utd = float(state.get("pending_utd", 0.0))
        set_rng_state(state["rng"])
        self._last_buffer_dir = state.get("buffer_dir")
        if state.get("buffer_dir"):
            self.replay_buffer.empty()
            self.replay_buffer.loads(self.run_dir / state["buffer_dir"])
        if self.logger is not None:
            self.logger.truncate_after(self.env_steps)
        print(f"[resume] {self.run_dir}: from {used.name} at env step {self.env_steps} "
              f"({len(self.replay_buffer)} transitions in the buffer)")
        return True

    def _log_losses(self) -> None:
        if self.logger is None or not self._last_losses:
            return
        flat = {}
        for phase, losses in self._last_losses.items():
            for k, v in losses.items():
                if isinstance(v, torch.Tensor) and v.numel() == 1:
                    flat[f"{phase}/{k}"] = float(v)
        self.logger.log(flat, self.env_steps)

    # ------------------------------------------------------------------ loop
    def fit(self, resume: bool = False) -> dict:
        """``train()``, first continuing from the run folder's checkpoint when ``resume``."""
        if resume:
            self.resume()
        return self.train()

    def train(self) -> dict:
        cfg = self.cfg
        remaining = cfg.total_steps - self.env_steps
        if remaining <= 0:
            return self.eval_history[-1] if self.eval_history else {}
        fpb = self.frames_per_batch
        warmup_left = max(cfg.warmup_steps - self.env_steps, 0)
        # the env stays open after the collector: train() may be called again (the trainer's
        # close() closes it)
        collector = Collector(self.env, self.agent.policy_explore, frames_per_batch=fpb,
                              total_frames=int(math.ceil(remaining / fpb)) * fpb,
                              init_random_frames=warmup_left)
        ckpt_every = cfg.checkpoint_every or cfg.eval_every
        bar = tqdm(total=cfg.total_steps, initial=self.env_steps, disable=not cfg.progress,
                   dynamic_ncols=True, desc=str(self.run_dir.name),
                   mininterval=0.5 if sys.stderr.isatty() else 30.0)  # sparse lines in log files
        t0, steps0 = time.perf_counter(), self.env_steps
        last_eval = float("nan")
        try:
            for data in collector:
                data = data.reshape(-1)  # [envs, time] -> one row per transition
                self.replay_buffer.extend(data)
                self.env_steps += data.numel()
                self.episodes += int(data["next", "done"].sum())
                n = self._updates_due(data)
                if n:
                    try:
                        self._run_phases(n)
                    except DivergenceError as err:
                        raise err.locate(self.env_steps, self._save_last_good(err)) from None
                    collector.update_policy_weights_()
                bar.update(data.numel())
                logged = self.env_steps % cfg.log_every < fpb
                evaluated = self.env_steps % cfg.eval_every < fpb
                if logged:
                    self._log_losses()
                if evaluated:
                    last_eval = self.evaluate()["return"]
                if logged or evaluated:
                    sps = (self.env_steps - steps0) / (time.perf_counter() - t0)
                    bar.set_postfix(sps=f"{sps:.0f}", eval_return=f"{last_eval:.2f}")
                if self.env_steps % ckpt_every < fpb:
                    self.save()
                if self.env_steps >= cfg.total_steps:
                    break
        except BaseException:
            bar.close()
            raise
        finally:
            collector.shutdown(close_env=False)
            elapsed = time.perf_counter() - t0
            self.steps_per_second = (self.env_steps - steps0) / max(elapsed, 1e-9)
        if not self.eval_history or self.eval_history[-1]["step"] != self.env_steps:
            self.evaluate()
            self.save()
        if self.eval_history:  # the bar's last line shows the final evaluation
            bar.set_postfix(sps=f"{self.steps_per_second:.0f}",  # close() prints it once
                            eval_return=f"{self.eval_history[-1]['return']:.2f}", refresh=False)
        bar.close()
        return self.eval_history[-1]

    def close(self) -> None:
        """Close the envs (a batched env's workers) and the logger; safe to call twice."""
        for env in (self.env, self.eval_env):
            if not env.is_closed:
                env.close()
        if self.logger is not None:
            self.logger.close()
