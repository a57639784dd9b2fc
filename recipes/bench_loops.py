"""Env steps per second of the training loops against Stable-Baselines3's SAC (docs/concepts/performance.md).

    pip install -e ".[bench]"
    python recipes/bench_loops.py --env Hopper-v5 --steps 500 --repeats 5 --threads 2 --interleave

Loops, each one gradient update per env step after a random warm-up, batch 256, 256x256
networks (every loop is the recipes' own Trainer, built from the shipped configs):
  sac      SAC (recipes/ch3_experts.py's config)
  airl     off-policy AIRL: one discriminator update (with gradient penalty) and one SAC update
           on a batch relabeled by the current reward, per env step (recipes/ch3_off_policy_airl.py,
           the per-step schedule)
  dac_td3  DAC with a TD3 generator (recipes/ch3_dac.py)
  sb3_sac  Stable-Baselines3's SAC with its defaults (the baseline a user would pick instead)
Settings (``--settings``): overrides of the shipped configs, ``default`` being none of them
(SETTINGS below). Each (loop, setting) is built once and warmed up (random steps, then updates
that compile), then timed ``--repeats`` times over ``--steps`` env steps. ``--interleave``
builds every loop first and times them round by round, one run of each per round, and reports
each round's ratio to SB3 (a slow spell of a shared machine hits both sides of a ratio).
``--device cuda`` runs our loops and SB3 on a GPU. Run it on an otherwise idle machine.
"""
from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time

import torch

# name -> overrides of the shipped configs ("default": the configs as they ship)
SETTINGS = {
    "default": [],
    "compile": ["agent.compile=true", "discriminator.compile=true"],
    "torchrl_sac": ["agent.sac_loss=torchrl"],  # TorchRL's SACLoss in place of FastSACLoss
    "num_envs4": ["env.num_envs=4"],  # 4 envs (SerialEnv), 4 transitions and 4 updates a batch
    "num_envs4_compile": ["env.num_envs=4", "agent.compile=true", "discriminator.compile=true"],
}
LOOPS = ("sac", "airl", "dac_td3", "sb3_sac")


def loop_config(loop: str, env_id: str, setting: str, warmup: int, threads: int,
                device: str = "cpu") -> tuple[str, list[str]]:
    """The config name and overrides of a loop: the same sizes for every loop (batch 256,
    256x256 networks, one update per env step), evaluation and logging out of the way."""
    common = [f"env.id={env_id}", f"env.device={device}", "agent.hidden=[256,256]",
              "trainer.batch_size=256", f"trainer.warmup_steps={warmup}",
              "trainer.eval_every=1000000000", "trainer.eval_episodes=1",
              "trainer.log_every=1000000000", "trainer.progress=false",
              "trainer.save_buffer=false", "logger.wandb=false", f"threads={threads}"]
    if loop == "sac":
        name, extra = "experts", ["agent.lr=3e-4", "agent.actor_every=1"]
    elif loop == "airl":
        name, extra = "off_policy_airl", ["trainer.schedule=step", "demos.n_trajectories=10",
                                          "agent.lr=3e-4", "agent.actor_every=1"]
    else:
        name, extra = "dac", ["trainer.schedule=step", "demos.n_trajectories=10"]
    lever = [o for o in SETTINGS[setting]
             if loop != "sac" or not o.startswith("discriminator.")]  # SAC has no D
    return name, common + extra + lever


def build_trainer(loop: str, env_id: str, setting: str, warmup: int, threads: int, run_dir: str,
                  device: str = "cpu"):
    from airl_torchrl.cli import compose
    from airl_torchrl.experiment import build_rl_run
    from airl_torchrl.imitation import build_imitation_run

    name, overrides = loop_config(loop, env_id, setting, warmup, threads, device)
    cfg = compose(name, overrides)
    build = build_rl_run if loop == "sac" else build_imitation_run
    return build(cfg, 0, run_dir)


class OursRunner:
    """One of our loops, built and warmed up (random steps, then updates that compile);
    :meth:`run` times ``steps`` more env steps."""

    def __init__(self, loop, env_id, setting, warmup, threads, compile_updates=100, device="cpu"):
        self._tmp = tempfile.TemporaryDirectory()
        self.trainer = build_trainer(loop, env_id, setting, warmup, threads, self._tmp.name, device)
        self.trainer.cfg.total_steps = warmup + compile_updates
        self.trainer.train()

    def run(self, steps: int) -> float:
        self.trainer.cfg.total_steps = self.trainer.env_steps + steps
        self.trainer.train()
        return self.trainer.steps_per_second

    def close(self) -> None:
        self.trainer.close()
        self._tmp.cleanup()


class SB3Runner:
    """Stable-Baselines3's SAC with its defaults, past ``warmup`` random steps and 100 updates."""

    def __init__(self, env_id, warmup, threads, device="cpu"):
        import gymnasium as gym
        from stable_baselines3 import SAC

        torch.set_num_threads(threads)
        self.model = SAC("MlpPolicy", gym.make(env_id), learning_starts=warmup, seed=0, verbose=0,
                         device=device)
        self.model.learn(total_timesteps=warmup + 100)

    def run(self, steps: int) -> float:
        t0 = time.perf_counter()
        self.model.learn(total_timesteps=steps, reset_num_timesteps=False)
        return steps / (time.perf_counter() - t0)

    def close(self) -> None:
        pass


def make_runner(loop, setting, args):
    if loop == "sb3_sac":
        return SB3Runner(args.env, args.warmup, args.threads, args.device)
    return OursRunner(loop, args.env, setting, args.warmup, args.threads, device=args.device)


def summary(rates):
    return {"median": statistics.median(rates), "min": min(rates), "max": max(rates)}


def paired_ratio(rates: list[float], base: list[float]) -> dict:
    """``rates`` over ``base`` round by round: median, min and max over rounds."""
    return summary([r / b for r, b in zip(rates, base)])


def paired_ratios(rates: dict[str, list[float]], base: str) -> dict[str, dict]:
    """:func:`paired_ratio` of every loop to ``base``."""
    return {name: paired_ratio(rs, rates[base]) for name, rs in rates.items()}


def time_loops(names, args) -> dict[str, list[float]]:
    """Env steps/s of each (loop, setting), ``args.repeats`` runs of ``args.steps`` each: one
    loop after the other, or (``args.interleave``) all built first, then round after round."""
    rates = {f"{loop}/{setting}": [] for loop, setting in names}
    if not args.interleave:
        for loop, setting in names:
            runner = make_runner(loop, setting, args)
            rates[f"{loop}/{setting}"] = [runner.run(args.steps) for _ in range(args.repeats)]
            runner.close()
        return rates
    runners = {f"{loop}/{setting}": make_runner(loop, setting, args) for loop, setting in names}
    for r in range(args.repeats):
        for name, runner in runners.items():
            rates[name].append(runner.run(args.steps))
        print(f"round {r + 1}: " + "  ".join(f"{k} {v[-1]:.1f}" for k, v in rates.items()), flush=True)
    for runner in runners.values():
        runner.close()
    return rates


def paired_report(rates: dict[str, list[float]], settings) -> dict:
    """Print and return the round-by-round ratios: each loop to SB3, and AIRL to SAC."""
    out = {}
    if "sb3_sac/sb3" in rates:
        out["paired_ratio_to_sb3"] = paired_ratios(rates, "sb3_sac/sb3")
    for setting in settings:
        airl, sac = f"airl/{setting}", f"sac/{setting}"
        if airl in rates and sac in rates:
            out.setdefault("paired_airl_over_sac", {})[setting] = paired_ratio(rates[airl], rates[sac])
    for what, ratios in out.items():
        for k, v in ratios.items():
            print(f"  {what} {k:26s} round by round: median {v['median']:.2f} "
                  f"(min {v['min']:.2f}, max {v['max']:.2f})")
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="Hopper-v5")
    p.add_argument("--loops", nargs="+", default=list(LOOPS), choices=LOOPS)
    p.add_argument("--settings", nargs="+", default=["default"], choices=list(SETTINGS))
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--warmup", type=int, default=1000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=torch.get_num_threads())
    p.add_argument("--interleave", action="store_true",
                   help="build every loop first, then time them round after round (one run of "
                        "each per round) and report each round's ratio to SB3 as well")
    p.add_argument("--device", default="cpu",
                   help="where our loops run (env.device) and SB3's SAC, e.g. cuda; MuJoCo "
                        "itself steps on the CPU")
    p.add_argument("--out", default=None, help="also write the results as JSON here")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    result = {"env": args.env, "threads": args.threads, "steps": args.steps,
              "device": args.device, "torch": torch.__version__,
              "interleave": args.interleave, "loops": {}}
    names = [(loop, setting) for loop in args.loops
             for setting in (["sb3"] if loop == "sb3_sac" else args.settings)]
    rates = time_loops(names, args)
    for name, rs in rates.items():
        result["loops"][name] = s = summary(rs)
        print(f"{name:28s} median {s['median']:7.1f} env steps/s "
              f"(min {s['min']:.1f}, max {s['max']:.1f})", flush=True)
    if args.interleave:
        result.update(rounds=rates, **paired_report(rates, args.settings))
    print(json.dumps(result))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
