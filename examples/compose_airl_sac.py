"""Off-policy AIRL in one screen: our AIRLLoss, AbsorbingState and LearnedReward composed with
TorchRL's own SACLoss, Collector, ParallelEnv and replay buffer, in a training loop of your
own (no airl_torchrl Trainer).

    python examples/compose_airl_sac.py                  # a smoke test (500 env steps)
    python examples/compose_airl_sac.py --num-envs 4     # 4 envs in TorchRL's ParallelEnv
    python examples/compose_airl_sac.py --env Hopper-v5 --steps 100000

After warm-up, each env step makes one discriminator step on an expert and a policy batch,
then one SAC step on a policy batch relabeled with the current r_psi(s) (DAC's per-step
schedule; with N envs, a collector batch of N transitions is followed by N of each).
Walk-through: docs/concepts/composition.md.
"""
import argparse
import functools

import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import ParallelEnv
from torchrl.objectives import SACLoss, SoftUpdate

from airl_torchrl import make_env
from airl_torchrl.artifacts import demos_path
from airl_torchrl.data import Demonstrations, load_demonstrations
from airl_torchrl.evaluation import evaluate
from airl_torchrl.modules import AIRLDiscriminator, make_qvalue, make_tanh_gaussian_actor
from airl_torchrl.objectives import AIRLLoss
from airl_torchrl.transforms import AbsorbingState, LearnedReward, wrap_absorbing_demonstrations


def absorbing_env(env_id: str, seed: int | None = None):
    """make_env's env with DAC's absorbing states (a fresh transform for every env)."""
    return make_env(env_id, seed=seed, transforms=[AbsorbingState()])


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="PointMazeLeft-v0", help="an env with shipped demonstrations")
    p.add_argument("--steps", type=int, default=500, help="env steps (default: a smoke test)")
    p.add_argument("--warmup", type=int, default=200, help="random-action steps before updates")
    p.add_argument("--num-envs", type=int, default=1, help="> 1: TorchRL's ParallelEnv of this many")
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--hidden", type=int, default=256, help="units of SAC's two hidden layers")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.steps <= max(args.warmup, args.batch_size):
        p.error("--steps must exceed --warmup and --batch-size (updates start after both)")
    torch.manual_seed(args.seed)

    # envs: one per worker process with --num-envs > 1 (TorchRL's ParallelEnv), each with its
    # own AbsorbingState; the expert data wrapped the same way (indicator, s_a, DAC's weights)
    if args.num_envs > 1:
        env = ParallelEnv(args.num_envs, functools.partial(absorbing_env, args.env))
        env.set_seed(args.seed)
    else:
        env = absorbing_env(args.env, seed=args.seed)
    demos = load_demonstrations(demos_path(args.env), env=make_env(args.env))
    wrapped = wrap_absorbing_demonstrations(demos.data.to_tensordict(),
                                            subsample=demos.metadata.get("subsample", 1))
    expert = Demonstrations(wrapped, demos.metadata).replay_buffer(args.batch_size)
    obs_spec = env.observation_spec_unbatched["observation"]
    act_spec = env.action_spec_unbatched
    actor = make_tanh_gaussian_actor(obs_spec, act_spec, hidden=(args.hidden,) * 2)
    qvalue = make_qvalue(obs_spec, act_spec, hidden=(args.hidden,) * 2)

    # AIRL: f = r_psi(s) + gamma h(s') - h(s), logit D = f - log pi(a|s) (eq. 3.1-3.3)
    disc = AIRLDiscriminator(obs_spec.shape[-1], act_spec.shape[-1], gamma=0.99, absorbing=True)
    airl = AIRLLoss(disc, actor, action_low=act_spec.space.low, action_high=act_spec.space.high)
    disc_opt = torch.optim.Adam(disc.parameters(), lr=1e-3)

    # TorchRL's SAC. It stacks its own copies of the Q parameters: optimise what the loss holds.
    sac = SACLoss(actor, qvalue, loss_function="l2", alpha_init=0.2, action_spec=act_spec)
    sac.make_value_estimator(gamma=0.99)
    sac_opt = torch.optim.Adam([*sac.actor_network_params.values(True, True),
                                *sac.qvalue_network_params.values(True, True), sac.log_alpha], lr=1e-3)
    target_update = SoftUpdate(sac, tau=0.005)

    # every sampled batch is relabeled with the current r_psi; stored env rewards stay as they are
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(args.steps), batch_size=args.batch_size,
                                    transform=LearnedReward(airl.reward))
    collector = Collector(env, actor, frames_per_batch=args.num_envs, total_frames=args.steps,
                          init_random_frames=args.warmup)
    try:
        for data in collector:
            data = data.reshape(-1)  # [envs, time] -> one row per transition
            buffer.extend(data)
            if len(buffer) < max(args.warmup, args.batch_size):
                continue
            for _ in range(data.numel()):  # one D and one SAC step per env step
                # discriminator: BCE with the expert labelled 1 and the policy 0, gradient penalty
                d = airl(TensorDict({"expert": expert.sample(), "policy": buffer.sample()}, []))
                disc_opt.zero_grad()
                (d["loss_discriminator"] + d["loss_gradient_penalty"]).backward()
                disc_opt.step()
                # generator: one SAC step on a relabeled batch
                s = sac(buffer.sample())
                sac_opt.zero_grad()
                (s["loss_actor"] + s["loss_qvalue"] + s["loss_alpha"]).backward()
                sac_opt.step()
                target_update.step()
    finally:
        collector.shutdown()  # closes the env: a ParallelEnv's workers stop

    result = evaluate(absorbing_env(args.env, seed=args.seed + 10_000), actor, episodes=5,
                      extra_rewards={"learned": airl.reward})
    result["loss_discriminator"] = float(d["loss_discriminator"].detach())
    print(f"eval return {result['return']:.2f} (under r_psi {result['return_learned']:.2f}), "
          f"discriminator loss {result['loss_discriminator']:.3f}")
    return {**result, "buffer": buffer, "airl": airl}


if __name__ == "__main__":
    main()
