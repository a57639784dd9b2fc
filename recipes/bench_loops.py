"""Env steps per second of the training loops, against Stable-Baselines3's SAC (docs/performance.md).

    pip install -e ".[bench]"
    python recipes/bench_loops.py --env Hopper-v5 --steps 1000 --repeats 3 --threads 2

Loops, each one gradient update per env step after a random warm-up, batch 256, 256x256 networks:
  sac      our SAC (Trainer + TorchRL SACLoss, or FastSACLoss with the sac_loss lever)
  airl     off-policy AIRL: one discriminator update (with gradient penalty) + one SAC update on
           batches relabeled by the current reward, per env step
  dac_td3  DAC with a TD3 generator, per-step schedule
  sb3_sac  Stable-Baselines3 SAC with its defaults (the baseline a user would pick instead)
Settings of our loops (``--settings``): ``plain`` (TorchRL Collector, eager update, for-loop
Adam, TorchRL SACLoss), each speed lever alone (``direct``, ``fused``, ``compile``, ``bf16``,
``sac_loss``), ``fast`` (the levers that keep the plain path's transitions and updates: direct +
fused + FastSACLoss) and ``fast_bf16`` / ``fast_compile`` / ``fast_dcompile`` (the
discriminator's update compiled); ``fast_manual`` (+ FastSACLoss' hand-derived gradients),
``fast_all_manual`` (+ D's too: the recipes' defaults), ``fast_all_manual_bf16`` and
``fast_all_manual_compile`` / ``fast_all_manual_bf16_compile`` (the written-out updates compiled);
``fast_all_manual_store`` (+ a buffer of only the keys the updates read) and
``fast_all_manual_store_bf16_compile``; ``fast_all_manual_store_lean`` (+ the lean stepper,
``lean``) and its ``_compile`` / ``_bf16_compile``; ``fast_all_manual_store_lean_buf`` (+ the lean
buffer, ``buf``: the recipes' defaults) and its ``_compile`` / ``_bf16_compile``. Each (loop, setting)
is built once, warmed up (random steps, then updates that compile), then timed ``--repeats``
times over ``--steps`` env steps; the median, min and max are printed, with the ratios to SB3.
Run it on an otherwise idle machine.
``--interleave`` builds every loop first and then times them in rounds, one run of each per
round, adding each round's ratio to SB3 (a shared machine's slow spells hit both sides of it).
``--device cuda`` runs our loops and SB3 on a GPU (``env.device``; timing and ``--phases``).
``--memory`` instead fills a 1M-transition buffer and reports the process' peak memory;
``--phases`` times each update phase (AIRL: discriminator, then SAC) in ms per call.
"""
from __future__ import annotations

import argparse
import json
import resource
import statistics
import tempfile
import time

import torch

LEVERS = {
    "plain": {},
    "direct": {"trainer.collector": "direct"},
    "fused": {"agent.fused_optimizer": True},
    "compile": {"agent.compile": True},
    "bf16": {"agent.bf16": True},
    "sac_loss": {"agent.sac_loss": "fast"},  # FastSACLoss (SAC-generator loops only)
    "dcompile": {"discriminator.compile": True},  # compiled D update (AIRL / DAC loops only)
    "manual": {"agent.backward": "manual"},  # FastSACLoss' hand-derived gradients (SAC generators)
    "dmanual": {"discriminator.backward": "manual"},  # D's hand-derived gradients (AIRL / DAC)
    "store": {"trainer.store": "update_keys"},  # the buffer keeps only the keys the updates read
    "lean": {"trainer.collector": "lean"},  # the gymnasium env stepped beneath TorchRL's
    "buf": {"trainer.buffer": "lean"},  # LeanReplayBuffer: TorchRL's add / sample by leaf
}
# the levers that keep the plain path's transitions and updates, then bf16 / compile on top
LEVERS["fast"] = {**LEVERS["direct"], **LEVERS["fused"], **LEVERS["sac_loss"]}
LEVERS["fast_bf16"] = {**LEVERS["fast"], **LEVERS["bf16"]}
LEVERS["fast_compile"] = {**LEVERS["fast"], **LEVERS["compile"]}
LEVERS["fast_dcompile"] = {**LEVERS["fast"], **LEVERS["dcompile"]}
LEVERS["fast_manual"] = {**LEVERS["fast"], **LEVERS["manual"]}
LEVERS["fast_manual_bf16"] = {**LEVERS["fast_manual"], **LEVERS["bf16"]}
LEVERS["fast_all_manual"] = {**LEVERS["fast_manual"], **LEVERS["dmanual"]}
LEVERS["fast_all_manual_bf16"] = {**LEVERS["fast_all_manual"], **LEVERS["bf16"]}
# the written-out updates compiled (the agent's and, for AIRL / DAC, the discriminator's)
LEVERS["fast_all_manual_compile"] = {**LEVERS["fast_all_manual"], **LEVERS["compile"],
                                     **LEVERS["dcompile"]}
LEVERS["fast_all_manual_bf16_compile"] = {**LEVERS["fast_all_manual_compile"], **LEVERS["bf16"]}
# + the lean buffer: the recipes' defaults, then with bf16 and compile on top
LEVERS["fast_all_manual_store"] = {**LEVERS["fast_all_manual"], **LEVERS["store"]}
LEVERS["fast_all_manual_store_compile"] = {**LEVERS["fast_all_manual_compile"], **LEVERS["store"]}
LEVERS["fast_all_manual_store_bf16_compile"] = {**LEVERS["fast_all_manual_bf16_compile"],
                                                **LEVERS["store"]}
# + the lean stepper (the recipes' defaults since the fifteenth session), then compile, bf16
LEVERS.update({name.replace("_store", "_store_lean"): {**LEVERS[name], **LEVERS["lean"]}
               for name in ("fast_all_manual_store", "fast_all_manual_store_compile",
                            "fast_all_manual_store_bf16_compile")})
# + the lean buffer (the recipes' defaults since the seventeenth session), then compile, bf16
LEVERS.update({name.replace("_lean", "_lean_buf"): {**LEVERS[name], **LEVERS["buf"]}
               for name in ("fast_all_manual_store_lean", "fast_all_manual_store_lean_compile",
                            "fast_all_manual_store_lean_bf16_compile")})
LOOPS = ("sac", "airl", "dac_td3", "sb3_sac")


def loop_config(loop: str, env_id: str, setting: str, warmup: int, threads: int,
                device: str = "cpu") -> tuple[str, list[str]]:
    common = [f"env.id={env_id}", f"env.device={device}", "agent.hidden=[256,256]", "trainer.batch_size=256",
              f"trainer.warmup_steps={warmup}", "trainer.eval_every=1000000000",
              "trainer.eval_episodes=1", "trainer.log_every=1000000000", "trainer.progress=false",
              "trainer.save_buffer=false", "logger.wandb=false", f"threads={threads}",
              # the plain baseline, whatever the configs' defaults; the levers override it
              "agent.fused_optimizer=false", "trainer.collector=torchrl",
              "agent.sac_loss=torchrl", "agent.backward=autograd", "trainer.store=all",
              "trainer.buffer=torchrl"]
    if loop == "sac":
        name, extra = "experts", ["agent.lr=3e-4", "agent.actor_every=1", "agent.learn_alpha=true"]
    elif loop == "airl":
        name, extra = "off_policy_airl", ["trainer.schedule=step", "demos.n_trajectories=10",
                                          "agent.lr=3e-4", "agent.actor_every=1"]
    else:
        name, extra = "dac", ["trainer.schedule=step", "demos.n_trajectories=10"]
    if loop != "sac":
        extra.append("discriminator.backward=autograd")
    lever = [f"{k}={str(v).lower()}" for k, v in LEVERS[setting].items()
             if loop != "sac" or not k.startswith("discriminator.")]  # SAC has no D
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
        self.trainer.logger.close()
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


def paired_ratio(rates: list[float], base: list[float]) -> dict:
    """``rates`` over ``base`` round by round (``--interleave``): a slow spell of a shared
    machine slows both sides of a ratio alike. Median, min and max over rounds."""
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
            print(f"  {what} {k:34s} round by round: median {v['median']:.2f} "
                  f"(min {v['min']:.2f}, max {v['max']:.2f})")
    return out


def peak_memory(env_id: str, buffer_transitions: int, threads: int) -> dict:
    """Peak RSS of a SAC run whose replay buffer holds ``buffer_transitions`` real transitions."""
    with tempfile.TemporaryDirectory() as tmp:
        trainer = build_trainer("sac", env_id, "fast_all_manual_store", 1000, threads, tmp)  # the defaults
        from airl_torchrl.trainer import make_replay_buffer

        # the default update phase samples from trainer.replay_buffer when it runs
        trainer.replay_buffer = make_replay_buffer(buffer_transitions, trainer.cfg.batch_size)
        trainer.cfg.total_steps = 2000
        trainer.train()  # 1000 random steps then 1000 updates
        chunk = trainer.replay_buffer.storage[: len(trainer.replay_buffer)].clone()
        while len(trainer.replay_buffer) < buffer_transitions:
            trainer.replay_buffer.extend(chunk[: buffer_transitions - len(trainer.replay_buffer)])
        trainer.cfg.total_steps = trainer.env_steps + 500
        trainer.train()  # keeps training with the full buffer
        storage_bytes = sum(t.numel() * t.element_size()
                            for t in trainer.replay_buffer.storage._storage.values(True, True))
        trainer.logger.close()
    return {"buffer_transitions": buffer_transitions, "buffer_bytes": storage_bytes,
            "peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}


def time_phases(loop: str, env_id: str, setting: str, threads: int, calls: int = 200,
                device: str = "cpu") -> dict:
    """Milliseconds per call of each update phase of a loop (AIRL: the discriminator update,
    then the SAC update on a relabeled batch), after 1,000 random steps and 100 updates."""
    with tempfile.TemporaryDirectory() as tmp:
        trainer = build_trainer(loop, env_id, setting, 1000, threads, tmp, device)
        trainer.cfg.total_steps = 1100
        trainer.train()
        out = {name: per_call_ms(phase, calls) for name, phase in trainer.phases}
        trainer.logger.close()
    return out


def per_call_ms(f, n: int = 300, warmup: int = 20) -> float:
    """Milliseconds per call of ``f()``, after ``warmup`` calls."""
    for _ in range(warmup):
        f()
    t0 = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t0) / n * 1e3


def summary(rates):
    return {"median": statistics.median(rates), "min": min(rates), "max": max(rates)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="Hopper-v5")
    p.add_argument("--loops", nargs="+", default=list(LOOPS), choices=LOOPS)
    p.add_argument("--settings", nargs="+", default=["plain", "fast", "fast_bf16"], choices=list(LEVERS))
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--warmup", type=int, default=1000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=torch.get_num_threads())
    p.add_argument("--memory", type=int, default=0, metavar="N",
                   help="instead: peak memory of a SAC run with an N-transition buffer")
    p.add_argument("--phases", action="store_true",
                   help="instead: ms per call of each update phase of each loop and setting")
    p.add_argument("--interleave", action="store_true",
                   help="build every loop first, then time them round after round (one run of "
                        "each per round) and report each round's ratio to SB3 as well")
    p.add_argument("--device", default="cpu",
                   help="where our loops run (env.device: networks, buffers, the TorchRL env's "
                        "tensors) and SB3's SAC: e.g. cuda, for GPU figures. MuJoCo itself steps "
                        "on the CPU, and the lean stepper falls back to direct stepping there")
    p.add_argument("--out", default=None, help="also write the results as JSON here")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    if args.memory:
        if args.device != "cpu":
            p.error("--memory measures the host's peak memory of a CPU run; leave --device out")
        result = peak_memory(args.env, args.memory, args.threads)
    elif args.phases:
        result = {"env": args.env, "threads": args.threads, "ms_per_call": {}}
        for loop in (lp for lp in args.loops if lp != "sb3_sac"):
            for setting in args.settings:
                ms = time_phases(loop, args.env, setting, args.threads, device=args.device)
                result["ms_per_call"][f"{loop}/{setting}"] = ms
                print(f"{loop:8s} {setting:10s} " + "  ".join(f"{k} {v:.2f} ms" for k, v in ms.items()),
                      flush=True)
    else:
        result = {"env": args.env, "threads": args.threads, "steps": args.steps,
                  "device": args.device, "torch": torch.__version__,
                  "interleave": args.interleave, "loops": {}}
        names = [(loop, setting) for loop in args.loops
                 for setting in (["sb3"] if loop == "sb3_sac" else args.settings)]
        rates = time_loops(names, args)
        for name, rs in rates.items():
            result["loops"][name] = s = summary(rs)
            print(f"{name:34s} median {s['median']:7.1f} env steps/s "
                  f"(min {s['min']:.1f}, max {s['max']:.1f})", flush=True)
        if args.interleave:
            result.update(rounds=rates, **paired_report(rates, args.settings))
        sb3 = result["loops"].get("sb3_sac/sb3", {}).get("median")
        if sb3:
            result["ratio_to_sb3"] = {k: v["median"] / sb3 for k, v in result["loops"].items()}
            for k, r in result["ratio_to_sb3"].items():
                print(f"  {k:22s} / SB3 SAC = {r:.2f}")
        for setting in args.settings:
            a, b = (result["loops"].get(f"{x}/{setting}", {}).get("median") for x in ("sac", "airl"))
            if a and b:
                print(f"  airl / sac ({setting}) = {b / a:.2f}")
    print(json.dumps(result))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
