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
import random
import sys
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.collectors import Collector
from torchrl.data import TensorDictReplayBuffer
from torchrl.envs import EnvBase
from tqdm.auto import tqdm

from airl_torchrl.agents import OffPolicyAgent
from airl_torchrl.checkpoints import LAST_GOOD, LATEST, Checkpoints, load_buffer, save_buffer
from airl_torchrl.data.replay import make_replay_buffer
from airl_torchrl.envs import env_rng_state, set_env_rng_state
from airl_torchrl.evaluation import evaluate, require_one_env
from airl_torchrl.guard import DivergenceError
from airl_torchrl.io import save_checkpoint
from airl_torchrl.logger import RunLogger
from airl_torchrl.transforms.absorbing import AbsorbingState

ABSORBING_COUNT = AbsorbingState.COUNT_KEY
# settings a resumed run takes on (the rest of its checkpoint's config must be unchanged): how
# long it runs, how often it evaluates, logs and checkpoints, its progress bar
RESUMABLE = ("trainer.total_steps", "trainer.eval_every", "trainer.eval_episodes",
             "trainer.checkpoint_every", "trainer.log_every", "trainer.progress",
             "trainer.save_buffer")
# options added since runs were first recorded: a checkpoint's config without one ran with
# the value given here, so resuming it with that value is no change
ADDED_OPTIONS = {"discriminator.gp_center": 1.0, "discriminator.behaviour_log_prob": False}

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
    # each checkpoint ends the running episodes (treated as at a time limit; the next start from
    # a reset), as resuming from it does: a killed and resumed run then equals an unbroken one
    checkpoint_ends_episode: bool = False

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
                 checkpoint_meta: Mapping | None = None,
                 warmup_log_prob_key: NestedKey | None = None):
        """``warmup_log_prob_key``: where the collecting policy writes its log pi, if it does
        (AIRL's ``behaviour_log_prob``); the warm-up's random transitions get there the uniform
        density of the action box their actions were drawn from."""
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
        self.checkpoints = Checkpoints(self.run_dir)
        self._saved_step: int | None = None  # the env step of the last checkpoint
        self._rng_at_checkpoint: tuple | None = None  # a resumed run's generators, to restore
        self.warmup_log_prob_key = warmup_log_prob_key
        if warmup_log_prob_key is not None:
            space = env.action_spec_unbatched.space
            self._uniform_log_density = float(-torch.log(space.high - space.low).sum())

    def _set_warmup_log_prob(self, data: TensorDictBase) -> None:
        """The collector draws warm-up actions uniformly from the action spec and leaves the
        policy's log-prob entry of those steps stale: write the uniform density there."""
        key = self.warmup_log_prob_key
        data.set(key, torch.full_like(data.get(key), self._uniform_log_density))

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

    def _updates_due(self, data: TensorDictBase, ended: torch.Tensor | None = None) -> int:
        """Updates owed for the transitions ``data`` (one row each): one per transition
        (``utd_ratio`` each) with the step schedule; with the episode schedule, one per env step
        of each episode that ends at a row of ``ended`` (default: the done rows; given by the
        episode schedule's cut at a checkpoint only)."""
        cfg = self.cfg
        ready = (self.env_steps >= cfg.warmup_steps
                 and len(self.replay_buffer) >= cfg.batch_size)
        if cfg.schedule == "step":
            n = data.numel()
        else:
            ended = data["next", "done"].reshape(-1) if ended is None else ended
            if not ended.any():
                return 0
            n = data["next", "step_count"].reshape(-1)[ended]
            if ("next", ABSORBING_COUNT) in data.keys(True):  # T env steps, not T + the s_a steps
                n = n - data["next", ABSORBING_COUNT].reshape(-1)[ended]
            n = int(n.sum())
        if not ready:
            return 0
        self._pending_utd += n * cfg.utd_ratio
        k = int(math.floor(self._pending_utd))
        self._pending_utd -= k
        return k

    def _update(self, n: int, collector: Collector) -> None:
        if n:
            try:
                self._run_phases(n)
            except DivergenceError as err:
                raise err.locate(self.env_steps, self._save_last_good(err)) from None
            collector.update_policy_weights_()

    def _checkpoint(self, batch: TensorDictBase, collector: Collector) -> None:
        if self.cfg.checkpoint_ends_episode:  # the cut episodes' updates, then the save
            self._end_episodes(batch, collector)
        self.save()

    def _end_episodes(self, batch: TensorDictBase, collector: Collector) -> None:
        """``trainer.checkpoint_ends_episode``: end the running episodes as a resume would (the
        episode schedule runs their updates, as at a time limit); the envs are reset after the
        checkpoint."""
        if self.cfg.schedule != "episode":  # the step schedule owes nothing at an episode's end
            return
        last = batch[..., -1].reshape(-1)  # each env's last frame
        self._update(self._updates_due(last, ended=~last["next", "done"].reshape(-1)), collector)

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
                 "env_rng": {"train": env_rng_state(self.env), "eval": env_rng_state(self.eval_env)},
                 **self.checkpoint_meta}
        for name, obj in self.extra_state.items():
            state[name] = obj.state_dict()
        return state

    def save(self, name: str = LATEST) -> Path:
        """Checkpoint everything a resumed run needs; the replay buffer's rows go beside it in
        ``buffer_<env_steps>/``, with a manifest of their files in the state
        (:mod:`airl_torchrl.checkpoints`)."""
        path = self.run_dir / name
        state = self.checkpoint_state()
        if self.cfg.save_buffer:
            folder = f"buffer_{self.env_steps}" + ("_last_good" if name == LAST_GOOD else "")
            state.update(save_buffer(self.replay_buffer, self.run_dir, folder))
        save_checkpoint(path, state, keep_previous=name == LATEST)
        self.checkpoints.saved(name, state.get("buffer_dir"))
        if name == LATEST:
            self._saved_step = self.env_steps
        return path

    def _save_last_good(self, err: DivergenceError) -> str:
        if err.state_is_good:  # the bad step was not applied: the current state is good
            return str(self.save(LAST_GOOD))
        good = self.run_dir / LATEST
        return str(good) if good.exists() else "none (diverged before the first checkpoint)"

    def resume(self) -> bool:
        try:
            return self._resume()
        except Exception as err:  # a damaged run folder, changed settings: one line in the CLI
            err.during_training = False
            raise

    def _resume(self) -> bool:
        """Continue from the run folder's last good checkpoint (its state and its buffer checked
        first; the previous one, as a whole, when either is damaged or missing); logs after it
        are dropped, so the evaluation log has no gap and no duplicate. Without a checkpoint
        the run starts from the beginning, its logs emptied; returns False then."""
        found = self.checkpoints.latest_good()
        if found is None:
            if self.logger is not None:
                self.logger.truncate_after(-1)
            print(f"[resume] {self.run_dir}: no checkpoint yet, starting from the beginning")
            return False
        state, used = found
        self._check_resumable(state.get("config"))
        self.agent.load_state_dict_full(state["agent"])
        for key, obj in self.extra_state.items():
            obj.load_state_dict(state[key])
        self.env_steps, self.episodes = int(state["env_steps"]), int(state["episodes"])
        self.eval_history = list(state["eval_history"])
        self._pending_utd = float(state.get("pending_utd", 0.0))
        self._rng_at_checkpoint = (state["rng"], state.get("env_rng", {}))
        self._restore_rng()
        if state.get("buffer_dir"):
            load_buffer(self.replay_buffer, self.run_dir, state)
        if self.logger is not None:
            self.logger.truncate_after(self.env_steps)
        self._saved_step = self.env_steps
        print(f"[resume] {self.run_dir}: from {used} at env step {self.env_steps} "
              f"({len(self.replay_buffer)} transitions in the buffer)")
        return True

    def _restore_rng(self) -> None:
        rng, env_rng = self._rng_at_checkpoint
        set_rng_state(rng)
        self._set_env_rng(env_rng)

    def _set_env_rng(self, saved: Mapping) -> None:
        """The envs' generators as they were at the checkpoint, so that the resumed run does not
        replay the first episodes' start states; a batched train env (whose workers' generators
        are not saved) is re-seeded from the run's seed and the env step instead."""
        for env, state in ((self.env, saved.get("train")), (self.eval_env, saved.get("eval"))):
            if state is not None and env_rng_state(env) is not None:
                set_env_rng_state(env, state)
            elif env is self.env:
                seed = int(self.checkpoint_meta.get("seed", 0))
                env.set_seed((seed * 1_000_003 + self.env_steps) % 2**31)

    def _check_resumable(self, saved: Mapping | None) -> None:
        """Refuse to resume with settings the checkpoint's run cannot take on (a changed
        learning rate would be ignored by the loaded optimizers, changed widths would not load),
        naming each with its two values; :data:`RESUMABLE` may change."""
        current = self.checkpoint_meta.get("config")
        if saved is None or current is None:  # a checkpoint of an older version, or a bare Trainer
            return
        saved = {**{k: v for k, v in ADDED_OPTIONS.items() if k in current}, **saved}
        changed = [f"{k} {saved.get(k, '(unset)')!r} -> {current.get(k, '(unset)')!r}"
                   for k in sorted(set(saved) | set(current))
                   if k not in RESUMABLE and saved.get(k) != current.get(k)]
        if changed:
            raise ValueError(f"resume=true with settings this run cannot take on: "
                             f"{', '.join(changed)}; resume with the run's own settings (its "
                             f"config.json) or start a new run (another run_dir, or overwrite=true)")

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
        if self.logger is not None:  # a resumed run's settings were accepted: record them
            self.logger.write_config()
        fpb = self.frames_per_batch
        warmup_left = max(cfg.warmup_steps - self.env_steps, 0)
        # the env stays open after the collector: train() may be called again (the trainer's
        # close() closes it)
        collector = Collector(self.env, self.agent.policy_explore, frames_per_batch=fpb,
                              total_frames=int(math.ceil(remaining / fpb)) * fpb,
                              init_random_frames=warmup_left)
        if self._rng_at_checkpoint is not None:
            # making the collector drew from the generators (a dry run of the policy, a reset):
            # start, as the unbroken run did after the checkpoint, from their saved states
            self._restore_rng()
            collector.reset()
            self._rng_at_checkpoint = None
        ckpt_every = cfg.checkpoint_every or cfg.eval_every
        bar = tqdm(total=cfg.total_steps, initial=self.env_steps, disable=not cfg.progress,
                   dynamic_ncols=True, desc=str(self.run_dir.name),
                   mininterval=0.5 if sys.stderr.isatty() else 30.0)  # sparse lines in log files
        t0, steps0 = time.perf_counter(), self.env_steps
        last_eval = float("nan")
        try:
            collected = 0
            for batch in collector:
                data = batch.reshape(-1)  # [envs, time] -> one row per transition
                # whole batches are random while the frames before them < init_random_frames
                if self.warmup_log_prob_key is not None and collected < warmup_left:
                    self._set_warmup_log_prob(data)
                collected += data.numel()
                self.replay_buffer.extend(data)
                self.env_steps += data.numel()
                self.episodes += int(data["next", "done"].sum())
                self._update(self._updates_due(data), collector)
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
                if self.env_steps >= cfg.total_steps:
                    break
                if self.env_steps % ckpt_every < fpb:
                    self._checkpoint(batch, collector)
                    if cfg.checkpoint_ends_episode:
                        collector.reset()
            self.steps_per_second = (self.env_steps - steps0) / max(time.perf_counter() - t0, 1e-9)
            if not self.eval_history or self.eval_history[-1]["step"] != self.env_steps:
                self.evaluate()
            if self._saved_step != self.env_steps:  # the final state is always checkpointed
                self._checkpoint(batch, collector)
        except BaseException as err:
            bar.close()
            # not a wrong input: the CLI shows its traceback (airl_torchrl.cli.console)
            err.during_training = True
            raise
        finally:
            collector.shutdown(close_env=False)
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
