"""Where an env step's time goes in the training loops (docs/performance_log.md, thirteenth session).

    python recipes/profile_step.py loop sac fast_all_manual_store_bf16_compile
    python recipes/profile_step.py parts sac fast_all_manual_store_bf16_compile
    python recipes/profile_step.py profile airl fast_all_manual_store_bf16_compile
    python recipes/profile_step.py pair airl fast_all_manual_store_bf16_compile

Each builds the loop of ``recipes/bench_loops.py`` (Hopper-v5, batch 256, 256x256 networks),
runs 1,000 random steps and 100 updates (compiling where compiling), then:
  loop     times the trainer's env iterator, buffer writes and each update phase over 3 x 500
           steps (ms per env step; "rest": the loop's own bookkeeping)
  parts    ms per call of the pieces: sampling, the update, the env step with the policy (the
           trainer's stepper), the buffer's add, D's phase (AIRL / DAC loops)
  profile  torch.profiler's table of 100 agent updates (and, for AIRL / DAC, 100 D updates)
           on pre-sampled batches (``--kernels``: inductor's kernels by name)
  pair     D's and the SAC update one after the other (2 threads) against at once in two
           threads (1 torch thread each): the compiled kernels hold the GIL
  flops    the matrix-product FLOPs of one agent update, its batch's relabeling and one D
           update (torch's FlopCounterMode), this CPU's best measured matmul rate, and the
           env steps/s that no implementation of this loop can pass on this CPU: every product
           at that rate, plus a bare gymnasium step, and nothing else
"""
from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_loops import LEVERS, LOOPS, build_trainer, per_call_ms  # noqa: E402


def time_loop(trainer, repeats: int = 3, steps: int = 500) -> None:
    import airl_torchrl.trainer as T

    acc = collections.Counter()

    def timed(name, f):
        def wrapper(*args, **kwargs):
            t0 = time.perf_counter()
            out = f(*args, **kwargs)
            acc[name] += time.perf_counter() - t0
            return out
        return wrapper

    trainer.replay_buffer.add = timed("store", trainer.replay_buffer.add)
    trainer.phases = [(name, timed(name, phase)) for name, phase in trainer.phases]
    make_stepper = trainer._stepper

    class TimedStepper:  # the trainer's stepper (direct or lean), its next() timed as "env"
        def __init__(self, stepper):
            self.stepper = stepper

        def __getattr__(self, name):
            return getattr(self.stepper, name)

        def __iter__(self):
            frames = iter(self.stepper)
            while True:
                t0 = time.perf_counter()
                try:
                    data = next(frames)
                except StopIteration:
                    return
                acc["env"] += time.perf_counter() - t0
                yield data

    trainer._stepper = lambda *args: TimedStepper(make_stepper(*args))
    for _ in range(repeats):
        acc.clear()
        trainer.cfg.total_steps = trainer.env_steps + steps
        t0 = time.perf_counter()
        trainer.train()
        total = time.perf_counter() - t0
        parts = "  ".join(f"{k} {v / steps * 1e3:.2f}" for k, v in acc.items())
        print(f"{trainer.steps_per_second:.1f} env steps/s; ms per env step: {total / steps * 1e3:.2f} = "
              f"{parts}  rest {(total - sum(acc.values())) / steps * 1e3:.2f}", flush=True)
    trainer._stepper = make_stepper


def time_parts(trainer) -> None:
    agent, rb = trainer.agent, trainer.replay_buffer
    rows = {"sample": rb.sample, "update (sample + agent.update)": lambda: agent.update(rb.sample())}
    policy = agent.fast_policy_explore or agent.policy_explore
    # the trainer's own stepper (direct or lean), with the policy from the first step on
    frames = iter(trainer._stepper(policy, 10**9, 0))
    rows["env step with the policy"] = lambda: next(frames)
    one = rb.storage[0]
    rows["buffer add (one transition)"] = lambda: rb.add(one)
    if len(trainer.phases) > 1:
        update = trainer.phases[0][1]
        rows["D sample"] = lambda: update.batch()
        rows["D phase"] = update
    for name, f in rows.items():
        print(f"{name:34s} {per_call_ms(f):.3f} ms", flush=True)


def profile(trainer, calls: int = 100) -> None:
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as torch_profile

    agent, rb = trainer.agent, trainer.replay_buffer
    runs = {"agent update": (agent.update, [rb.sample() for _ in range(calls + 20)])}
    if len(trainer.phases) > 1:
        update = trainer.phases[0][1]
        runs["D forward + backward"] = (update._forward_backward,
                                        [update.batch() for _ in range(calls + 20)])
    for name, (f, batches) in runs.items():
        for b in batches[:20]:
            f(b)
        with torch_profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
            for b in batches[20:]:
                f(b)
        print(f"--- {name}, {calls} calls")
        print(prof.key_averages(group_by_input_shape=True).table(sort_by="self_cpu_time_total",
                                                                 row_limit=25))


def pair(trainer, threads: int, calls: int = 200) -> None:
    if len(trainer.phases) < 2:
        raise SystemExit("pair needs a loop with a discriminator (airl, dac_td3)")
    agent, update = trainer.agent, trainer.phases[0][1]
    keys = tuple(k for g in agent.groups for k in g.loss_keys)
    sac_batches = [trainer.replay_buffer.sample() for _ in range(calls)]
    d_batches = [update.batch() for _ in range(calls)]

    def d_grads(i):
        update.optimizer.zero_grad(set_to_none=True)
        update._forward_backward(d_batches[i])

    def sac_grads(i):
        for g in agent.groups:
            g.optimizer.zero_grad(set_to_none=True)
        agent._forward_backward(sac_batches[i], keys)

    pool = ThreadPoolExecutor(1)

    def both_at_once(i):
        pending = pool.submit(d_grads, i)
        sac_grads(i)
        pending.result()

    def timed(f, n_threads):
        torch.set_num_threads(n_threads)
        for i in range(20):
            f(i)
        t0 = time.perf_counter()
        for i in range(calls):
            f(i)
        return (time.perf_counter() - t0) / calls * 1e3

    for _ in range(2):
        print(f"D alone {timed(d_grads, threads):.2f} ms, SAC alone {timed(sac_grads, threads):.2f} ms, "
              f"one after the other {timed(lambda i: (d_grads(i), sac_grads(i)), threads):.2f} ms, "
              f"at once (1 thread each) {timed(both_at_once, 1):.2f} ms", flush=True)
    torch.set_num_threads(threads)


def matmul_rate(threads: int) -> float:
    """The best GFLOP/s of torch.mm on the products these networks make (256- and 100-wide)."""
    torch.set_num_threads(threads)
    rates = []
    for m, k, n in [(512, 256, 256), (1024, 256, 256), (1536, 100, 100), (256, 256, 256)]:
        x, w = torch.randn(m, k), torch.randn(k, n)
        rates.append(2 * m * k * n / per_call_ms(lambda: torch.mm(x, w), 1000) / 1e6)
    return max(rates)


def bare_env_step_ms(env_id: str = "Hopper-v5") -> float:
    """A gymnasium step with a fixed random action, resetting at episode ends."""
    import gymnasium as gym

    env = gym.make(env_id)
    env.reset(seed=0)
    action = env.action_space.sample()

    def step():
        if any(env.step(action)[2:4]):
            env.reset()
    return per_call_ms(step, 3000)


def flops(trainer, threads: int) -> None:
    from torch.utils.flop_counter import FlopCounterMode

    agent, rb = trainer.agent, trainer.replay_buffer
    keys = tuple(k for g in agent.groups for k in g.loss_keys)
    counted = {}

    def count(name, f):
        with FlopCounterMode(display=False) as counter:
            f()
        counted[name] = counter.get_total_flops()

    batch = rb.sample()
    count("relabeled batch (sample)", rb.sample)
    # the eager update's products: compiling fuses the elementwise work, not the products
    count("agent update", lambda: agent._forward_backward_eager(batch, keys))
    if len(trainer.phases) > 1:
        update = trainer.phases[0][1]
        d_in = update.batch()
        count("D update", lambda: update.forward_backward_uncompiled(d_in))
    for g in agent.groups:
        g.optimizer.zero_grad(set_to_none=True)
    rate, env_ms = matmul_rate(threads), bare_env_step_ms()
    total = sum(counted.values())
    for name, n in counted.items():
        print(f"{name:26s} {n / 1e6:8.1f} MFLOP  {n / rate / 1e6:.2f} ms at the best rate")
    floor_ms = total / rate / 1e6 + env_ms
    print(f"best matmul rate {rate:.0f} GFLOP/s ({threads} threads); bare gymnasium step {env_ms:.3f} ms")
    print(f"no implementation passes {1e3 / floor_ms:.0f} env steps/s here "
          f"({floor_ms:.2f} ms per env step: every product at the best rate, plus the bare step)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=("loop", "parts", "profile", "pair", "flops"))
    p.add_argument("loop", choices=[lp for lp in LOOPS if lp != "sb3_sac"])
    p.add_argument("setting", choices=list(LEVERS))
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--kernels", action="store_true",
                   help="profile: name inductor's generated kernels in the table (else one row per graph)")
    args = p.parse_args()
    if args.kernels:
        import torch._inductor.config as inductor_config

        inductor_config.cpp.enable_kernel_profile = True
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        trainer = build_trainer(args.loop, "Hopper-v5", args.setting, 1000, args.threads, tmp)
        if args.what == "loop" and trainer.cfg.collector not in ("direct", "lean"):
            raise SystemExit("loop times the trainer's own stepper: use a setting with "
                             "trainer.collector=direct or lean")
        trainer.cfg.total_steps = 1100  # random steps, then updates that compile
        trainer.train()
        {"loop": time_loop, "parts": time_parts, "profile": profile,
         "pair": lambda t: pair(t, args.threads),
         "flops": lambda t: flops(t, args.threads)}[args.what](trainer)
        trainer.logger.close()


if __name__ == "__main__":
    main()
