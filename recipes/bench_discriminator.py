"""AIRL's discriminator update three ways, interleaved in one process (docs/performance.md):
the gradient penalty by autograd's double backward, by the closed-form input gradient (the
default), and closed form + ``discriminator.compile``. Hopper-v5 shapes (11 entries + the
absorbing indicator, 3 actions), batch 256 expert + 256 policy, D 2 x 100 tanh, log pi of a
256x256 FastSACLoss actor. The batches are fixed random tensors, so only the update is timed.

    python recipes/bench_discriminator.py --threads 2
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict

from airl_torchrl import make_env
from airl_torchrl.agents import AgentConfig, make_agent
from airl_torchrl.imitation import DiscriminatorUpdate
from airl_torchrl.modules import AIRLDiscriminator
from airl_torchrl.objectives import AIRLLoss
from airl_torchrl.transforms import AbsorbingState

OBS, ACT = 12, 3


class FixedBatches:
    """Stands in for the expert buffer (``sample``) and the policy buffer (``storage[idx]``)."""

    def __init__(self, n: int = 512, copies: int = 4):
        self.data = [TensorDict({"observation": torch.randn(n, OBS), "action": torch.rand(n, ACT) * 2 - 1,
                                 ("next", "observation"): torch.randn(n, OBS),
                                 ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool)}, [n])
                     for _ in range(copies)]
        self.calls, self.storage = 0, self

    def __len__(self):
        return len(self.data[0])

    def __getitem__(self, idx):
        self.calls += 1
        return self.data[self.calls % len(self.data)][idx]

    def sample(self, n):
        return self[torch.arange(n)]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--calls", type=int, default=40)
    p.add_argument("--repeats", type=int, default=7)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    agent = make_agent(make_env("Hopper-v5", seed=0, transforms=[AbsorbingState()]), AgentConfig(sac_loss="fast"))
    updates = {}
    for name, closed_form, compile in (("autograd penalty", False, False), ("closed form", True, False),
                                       ("closed form + compile", True, True)):
        disc = AIRLDiscriminator(OBS, ACT, 0.99, absorbing=True)
        loss = AIRLLoss(disc, agent.loss.actor_network, policy_log_prob=agent.loss.log_prob,
                        closed_form_gp=closed_form)
        optimizer = torch.optim.Adam(disc.parameters(), lr=1e-3, fused=True)
        updates[name] = DiscriminatorUpdate(loss, optimizer, FixedBatches(), FixedBatches(), 256,
                                            compile=compile)
    for update in updates.values():  # warm-up; compiles
        for _ in range(5):
            update()
    ms = {name: [] for name in updates}
    for _ in range(args.repeats):
        for name, update in updates.items():
            t0 = time.perf_counter()
            for _ in range(args.calls):
                update()
            ms[name].append((time.perf_counter() - t0) / args.calls * 1e3)
    base = statistics.median(ms["autograd penalty"])
    for name, t in ms.items():
        print(f"{name:22s} ms per D update: median {statistics.median(t):.2f} (min {min(t):.2f}, "
              f"max {max(t):.2f}), {base / statistics.median(t):.2f}x the autograd penalty's speed")


if __name__ == "__main__":
    main()
