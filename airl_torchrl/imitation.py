"""Off-policy AIRL and DAC as a composition (thesis chapter 3):

    env (+ AbsorbingState)  ->  Collector  ->  replay buffer (+ LearnedReward(discriminator))
    expert buffer (wrapped the same way)   ->  AIRLLoss / DACLoss  ->  discriminator phase
    TorchRL SACLoss / TD3Loss on the relabeled batches          ->  generator phase

run by the one training loop with the ``episode`` schedule (Algorithm 1) or the ``step``
schedule (DAC). The learned reward is saved as an artifact loadable on its own.
"""
from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Mapping, Sequence

import torch
from tensordict import TensorDict, TensorDictBase, unravel_key

from airl_torchrl.agents import save_policy, set_fused
from airl_torchrl.artifacts import demos_path
from airl_torchrl.config_check import check_keys, config_from_dict, flag
from airl_torchrl.data import Demonstrations, load_demonstrations
from airl_torchrl.data.lean_buffer import LeanReplayBuffer
from airl_torchrl.envs import make_env
from airl_torchrl.guard import check_finite, check_losses_and_grads, norm_of, optimizer_params
from airl_torchrl.guard import raise_unapplied
from airl_torchrl.io import load_checkpoint, save_checkpoint
from airl_torchrl.modules import AIRLDiscriminator, DACDiscriminator
from airl_torchrl.modules.networks import layer_widths
from airl_torchrl.modules.discriminators import REWARD_INPUTS
from airl_torchrl.objectives import IMPLEMENTATIONS, AIRLLoss, DACLoss, FastSACLoss
from airl_torchrl.objectives.airl import GENERATOR_REWARDS
from airl_torchrl.optim import adam_inputs, check_guardable, guarded_adam_step
from airl_torchrl.trainer import Trainer, make_replay_buffer
from airl_torchrl.transforms import (AbsorbingState, DemoStartStates, LearnedReward,
                                     wrap_absorbing_demonstrations)
from airl_torchrl.transforms.absorbing import absorbing_indicator

METHODS = ("airl", "dac")
D_LOSSES = ("loss_discriminator", "loss_gradient_penalty")  # D's update minimises their sum


@dataclass
class DiscriminatorConfig:
    method: str = "airl"                 # airl | dac
    reward_input: str = "state"          # AIRL g = r_psi(s) | r_psi(s, a)
    generator_reward: str = "reward_net"  # AIRL: reward_net (r_psi) | airl (f - log pi)
    implementation: int | None = None    # thesis 3.2.3 preset 1-4 (overrides the two above)
    hidden: Sequence[int] = (100, 100)
    activation: str = "tanh"
    lr: float = 1e-3
    gp_weight: float = 10.0
    batch_size: int = 256
    # D's policy batch from the last policy_window transitions (None: the whole buffer, as in
    # the thesis). AIRL's logit f - log pi scores buffer actions under the *current* pi; actions
    # of long-gone policies get log pi -> -inf once pi narrows, and D can no longer classify.
    policy_window: int | None = None
    # AIRL: g, h and the gradient penalty on states normalised by the expert's state mean/std
    normalize_obs: bool = False
    # stop training D after this many updates (None: train it throughout): the generator then
    # optimises a fixed r_psi, e.g. while its entropy target is annealed (docs/results_ch3.md)
    max_updates: int | None = None
    # torch.compile D's loss forward + backward (needs the closed-form gradient penalty: tanh or
    # ReLU networks); docs/performance.md
    compile: bool = False
    # D's gradients: "autograd" or "manual" (written out, AdversarialLoss.forward_backward: the
    # same gradients to float rounding; needs the closed-form penalty's Tanh / ReLU MLPs)
    backward: str = "autograd"

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"discriminator.method must be one of {METHODS}, got {self.method!r}")
        if self.implementation is not None:
            if self.implementation not in IMPLEMENTATIONS:
                raise ValueError(f"implementation must be one of {sorted(IMPLEMENTATIONS)}")
            self.reward_input, self.generator_reward = IMPLEMENTATIONS[self.implementation]
        if self.reward_input not in REWARD_INPUTS:
            raise ValueError(f"discriminator.reward_input must be one of {REWARD_INPUTS}, "
                             f"got {self.reward_input!r}")
        if self.generator_reward not in GENERATOR_REWARDS:
            raise ValueError(f"discriminator.generator_reward must be one of "
                             f"{GENERATOR_REWARDS}, got {self.generator_reward!r}")
        if not self.lr > 0 or self.batch_size <= 0:
            raise ValueError("discriminator lr and batch_size must be positive")
        if self.policy_window is not None and (not isinstance(self.policy_window, int)
                                               or self.policy_window < self.batch_size):
            raise ValueError(f"discriminator.policy_window ({self.policy_window!r}) must be null "
                             f"or an integer of at least the batch size ({self.batch_size})")
        if self.max_updates is not None and (not isinstance(self.max_updates, int)
                                             or self.max_updates < 0):
            raise ValueError(f"discriminator.max_updates must be null or a non-negative integer, "
                             f"got {self.max_updates!r}")
        self.hidden = layer_widths("discriminator.hidden", self.hidden)
        if self.backward not in ("autograd", "manual"):
            raise ValueError(f"discriminator.backward must be 'autograd' or 'manual', "
                             f"got {self.backward!r}")
        if self.normalize_obs and self.method != "airl":
            raise ValueError("discriminator.normalize_obs is implemented for AIRL only")


def discriminator_config(d: Mapping) -> DiscriminatorConfig:
    return config_from_dict(DiscriminatorConfig, d, "discriminator")


def check_imitation_config(cfg: Mapping) -> None:
    """Every check of an imitation run's config that needs no env or data (clear errors
    before a run folder is made)."""
    from airl_torchrl.experiment import validate_rl_config

    validate_rl_config(cfg)
    discriminator_config(cfg["discriminator"])
    flag(cfg, "absorbing", True)
    check_keys(cfg.get("demos"), ("path", "n_trajectories", "start_prob"), "demos")


def load_expert_data(cfg: Mapping, env_id: str, base_env, absorbing: bool) -> Demonstrations:
    """Load the demonstrations (shipped ones by default), keep ``n_trajectories`` and wrap them
    with absorbing states when the learner uses them."""
    dcfg = cfg.get("demos", {}) or {}
    path = dcfg.get("path") or demos_path(env_id)
    demos = load_demonstrations(path, env=base_env)
    if demos.metadata.get("env_id") not in (None, env_id):
        raise ValueError(f"demonstrations {path} are of {demos.metadata['env_id']!r}, "
                         f"the learner's env is {env_id!r}")
    n = dcfg.get("n_trajectories")
    data = demos.data.to_tensordict()  # an in-memory copy of the memory-mapped data
    if n is not None:
        available = int(data["episode"].max()) + 1
        if not 1 <= int(n) <= available:
            raise ValueError(f"demos.n_trajectories must be in [1, {available}], got {n}")
        data = data[data["episode"] < int(n)]
    meta = dict(demos.metadata)
    if absorbing:
        data = wrap_absorbing_demonstrations(data, subsample=int(meta.get("subsample", 1)))
        meta["absorbing"] = True
    return Demonstrations(data, meta)


def real_observations(expert: Demonstrations, absorbing: bool) -> torch.Tensor:
    """The demonstrations' observations without the absorbing states' rows (the indicator
    column, 0 on every row left, stays)."""
    obs = expert.data["observation"].float()
    return obs[~absorbing_indicator(obs).squeeze(-1)] if absorbing else obs


def expert_state_stats(expert: Demonstrations, absorbing: bool, min_scale: float = 1e-2):
    """Mean and std of the expert's observations (absorbing states excluded; the absorbing
    indicator itself keeps loc 0, scale 1). An entry constant in the expert data keeps scale 1;
    ``min_scale`` bounds how much a nearly constant one is magnified."""
    obs = real_observations(expert, absorbing)
    loc, std = obs.mean(0), obs.std(0)
    scale = torch.where(std < 1e-6, torch.ones_like(std), std.clamp_min(min_scale))
    if absorbing:
        loc[-1], scale[-1] = 0.0, 1.0
    return loc, scale


def expert_obs_norm(agent_cfg: Mapping, expert, absorbing: bool) -> dict:
    """``agent.obs_norm=expert``: ``agent_cfg`` with obs_loc / obs_scale set to the expert's state
    mean and std (unless given); otherwise unchanged. ``expert``: the demonstrations, or a
    function that loads them (called only when needed)."""
    if agent_cfg.get("obs_norm") != "expert" or agent_cfg.get("obs_loc") is not None:
        return dict(agent_cfg)
    loc, scale = expert_state_stats(expert if isinstance(expert, Demonstrations) else expert(),
                                    absorbing)
    return {**agent_cfg, "obs_loc": loc.tolist(), "obs_scale": scale.tolist()}


def demo_starts(cfg: Mapping, expert: Demonstrations, absorbing: bool, seed: int) -> list:
    """``demos.start_prob`` > 0: a ``DemoStartStates`` that starts that share of the training
    episodes from the demonstrations' (real, not absorbing) states; else nothing."""
    prob = float((cfg.get("demos") or {}).get("start_prob") or 0.0)
    if not 0.0 <= prob <= 1.0:
        raise ValueError(f"demos.start_prob must be in [0, 1], got {prob}")
    if prob == 0.0:
        return []
    obs = real_observations(expert, absorbing)
    if absorbing:
        obs = obs[:, :-1]  # the env's own observation, without the indicator
    return [DemoStartStates(obs, prob, generator=torch.Generator().manual_seed(seed + 20_000))]


class DiscriminatorUpdate:
    """One discriminator step on a fresh expert batch and a fresh policy batch."""

    def __init__(self, loss, optimizer, expert_buffer, policy_buffer, batch_size: int,
                 policy_window: int | None = None, max_updates: int | None = None,
                 compile: bool = False, backward: str = "autograd"):
        self.loss, self.optimizer = loss, optimizer
        self.expert_buffer, self.policy_buffer = expert_buffer, policy_buffer
        self.batch_size, self.policy_window = batch_size, policy_window
        self.max_updates = max_updates
        self.updates = 0
        self._forward_backward = self._forward_backward_eager
        if backward == "manual":
            if getattr(loss.discriminator, "closed_form_input_grads", False):
                self._forward_backward = loss.forward_backward
            else:  # a default must not break a valid config: autograd, said once
                warnings.warn(f"discriminator.backward=manual needs tanh or relu networks; "
                              f"{type(loss.discriminator).__name__} has others, so D uses autograd")
        # what compile wraps: the written-out (backward="manual") or autograd gradients
        self.forward_backward_uncompiled = self._forward_backward
        self._guarded_step = None
        if compile:
            if loss.gp_weight > 0 and not loss.closed_form_gp:
                raise ValueError("discriminator.compile needs the closed-form gradient penalty "
                                 "(tanh or relu networks): torch.compile cannot trace the double "
                                 f"backward of {type(loss.discriminator).__name__}'s penalty")
            if self._forward_backward == loss.forward_backward:
                # no autograd in the graph: the guard and Adam's step go in it too
                check_guardable(optimizer)
                self._guarded_step = torch.compile(self._guarded_step_eager, dynamic=False)
            # fresh batches of one size: one graph, no recompiles
            self._forward_backward = torch.compile(self._forward_backward, dynamic=False)

    def _forward_backward_eager(self, batch: TensorDict) -> TensorDict:
        out = self.loss(batch)
        sum(out[k] for k in D_LOSSES).backward()
        return out.detach()

    def _guarded_step_eager(self, batch: TensorDict, groups: list[tuple], lrs: list[torch.Tensor]):
        """The written-out gradients and Adam's step, applied only if all is finite."""
        out = self.loss.forward_backward(batch)
        ok = guarded_adam_step(groups, lrs, [out[k] for k in D_LOSSES])
        return out, ok

    @property
    def steps_taken(self) -> int:
        """Optimizer steps so far: Adam's own counter, so a resumed run keeps its count."""
        for state in self.optimizer.state.values():
            return int(state["step"])
        return 0

    def policy_indices(self) -> torch.Tensor:
        """Storage indices of D's policy batch: uniform over the buffer, or over its last
        ``policy_window`` transitions (the buffer is a ring: the newest sits before the cursor)."""
        n = len(self.policy_buffer)
        if self.policy_window is None or self.policy_window >= n:
            return torch.randint(n, (self.batch_size,))
        age = torch.randint(self.policy_window, (self.batch_size,))  # 0: the newest
        return (self.policy_buffer._writer._cursor - 1 - age) % n

    def expert_batch(self) -> TensorDictBase:
        """An expert batch: the expert buffer's ``sample`` (a ``LeanReplayBuffer``, as
        :func:`build_imitation_run` makes with ``trainer.buffer=lean``, reads its storage by
        leaf at the sampler's own draw)."""
        return self.expert_buffer.sample(self.batch_size)

    def batch(self) -> TensorDict:
        """D's batch: ``{"expert": ..., "policy": ...}``. The policy half is read from the
        storage directly: the generator's buffer would relabel it with LearnedReward, which D
        does not use."""
        idx = self.policy_indices()  # drawn first, then the expert's (the runs' RNG order)
        pb = self.policy_buffer  # a LeanReplayBuffer reads the same rows by leaf
        policy = pb.read(idx) if isinstance(pb, LeanReplayBuffer) else pb.storage[idx]
        return TensorDict({"expert": self.expert_batch(), "policy": policy}, [])

    def __call__(self):
        if self.max_updates is not None and self.steps_taken >= self.max_updates:
            return None  # D is frozen: nothing to train or log
        batch = self.batch()
        name, step = type(self.loss).__name__, self.updates
        self.optimizer.zero_grad(set_to_none=True)
        params = optimizer_params(self.optimizer)
        groups = {"discriminator": params}
        if self._guarded_step is not None:  # one graph, one host sync
            out, ok = self._guarded_step(batch, *adam_inputs([self.optimizer]))
            if not bool(ok):  # nothing was applied: name what is not finite
                raise_unapplied({k: out[k] for k in D_LOSSES}, groups, name, step)
        else:
            out = self._forward_backward(batch)
            check_losses_and_grads({k: out[k] for k in D_LOSSES}, groups, name, step)
            self.optimizer.step()
            check_finite("parameter of discriminator", norm_of(params), name, step,
                         state_is_good=False)
        self.updates += 1
        return out


def half_keys(loss, half) -> list:
    """The keys a discriminator loss reads of one half (``"expert"`` or ``"policy"``, or a nested
    key) of its batch, without the half's prefix."""
    prefix = unravel_key(half)
    prefix = prefix if isinstance(prefix, tuple) else (prefix,)
    return [k[len(prefix):] for k in map(unravel_key, loss.in_keys)
            if isinstance(k, tuple) and k[:len(prefix)] == prefix]


def build_imitation_run(cfg: Mapping, seed: int, run_dir: str | Path) -> Trainer:
    from airl_torchrl.experiment import build_run_parts, to_dict

    cfg = to_dict(cfg)
    if cfg["trainer"].get("eval_critic"):
        raise ValueError("trainer.eval_critic: the critic learns the discriminator's reward, the "
                         "Monte-Carlo return is the env's; not comparable")
    absorbing = flag(cfg, "absorbing", True)
    dcfg = discriminator_config(cfg["discriminator"])
    if dcfg.method == "airl" and cfg["agent"].get("algorithm", "sac") != "sac":
        raise ValueError("off-policy AIRL needs a SAC generator (log pi(a|s) enters D); "
                         f"got agent.algorithm={cfg['agent']['algorithm']!r}")
    env_id = cfg["env"]["id"]
    expert = load_expert_data(cfg, env_id, make_env(env_id), absorbing)
    cfg["agent"] = expert_obs_norm(cfg["agent"], expert, absorbing)
    indicator = lambda: [AbsorbingState()] if absorbing else []  # noqa: E731  (fresh per env)
    p = build_run_parts(cfg, seed, run_dir, eval_env_transforms=indicator,  # the env's start
                        env_transforms=lambda: [*demo_starts(cfg, expert, absorbing, seed), *indicator()])
    env, agent, device = p.env, p.agent, cfg["env"].get("device", "cpu")
    expert.check_env(env)
    obs_dim = env.observation_spec[p.agent_cfg.obs_key].shape[-1]
    act_spec = env.action_spec_unbatched
    act_dim = act_spec.shape[-1]
    if dcfg.method == "airl":
        disc = AIRLDiscriminator(obs_dim, act_dim, p.agent_cfg.gamma, dcfg.reward_input,
                                 dcfg.hidden, dcfg.activation, absorbing=absorbing,
                                 normalize_obs=dcfg.normalize_obs)
        if dcfg.normalize_obs:
            disc.set_obs_normalization(*expert_state_stats(expert, absorbing))
        # FastSACLoss scores actions in closed form (same density as the actor's TanhNormal)
        fast_log_prob = agent.loss.log_prob if isinstance(agent.loss, FastSACLoss) else None
        loss = AIRLLoss(disc, agent.policy_eval, generator_reward=dcfg.generator_reward,
                        gp_weight=dcfg.gp_weight, action_low=act_spec.space.low,
                        action_high=act_spec.space.high, policy_log_prob=fast_log_prob)
    else:
        disc = DACDiscriminator(obs_dim, act_dim, dcfg.hidden, dcfg.activation, absorbing=absorbing)
        loss = DACLoss(disc, gp_weight=dcfg.gp_weight)
    loss.to(device)
    fused = p.agent_cfg.fused_optimizer
    disc_opt = torch.optim.Adam(disc.parameters(), lr=dcfg.lr, fused=fused or None)
    disc_opt.register_load_state_dict_post_hook(lambda opt: set_fused(opt, fused))  # on resume
    # the generator's buffer relabels every sampled batch with the current discriminator
    tcfg = p.trainer_cfg
    replay_buffer = make_replay_buffer(tcfg.buffer_size, tcfg.batch_size, device, tcfg.buffer)
    # the relabeling runs on every sampled batch, of one size: compiled with D, one graph
    reward_fn = torch.compile(loss.reward, dynamic=False) if dcfg.compile else loss.reward
    replay_buffer.append_transform(LearnedReward(reward_fn))
    # only what D reads of the expert's transitions (and the absorbing states' weights)
    expert_buffer = expert.replay_buffer(
        dcfg.batch_size, device=device,
        keys=[*half_keys(loss, loss.tensor_keys.expert), loss.tensor_keys.weight], kind=tcfg.buffer)
    disc_update = DiscriminatorUpdate(loss, disc_opt, expert_buffer, replay_buffer, dcfg.batch_size,
                                      dcfg.policy_window, dcfg.max_updates, dcfg.compile,
                                      dcfg.backward)
    phases = [("discriminator", disc_update),
              ("agent", lambda: agent.update(replay_buffer.sample()))]
    reward_meta = {"env_id": p.env_id, "method": dcfg.method, "absorbing": absorbing,
                   "gamma": p.agent_cfg.gamma, "discriminator_config": asdict(dcfg),
                   "obs_dim": obs_dim, "act_dim": act_dim}
    trainer = Trainer(tcfg, env, p.eval_env, agent, run_dir, logger=p.logger,
                      replay_buffer=replay_buffer, phases=phases,
                      extra_eval_rewards={"learned": loss.reward},
                      extra_state={"discriminator": disc, "discriminator_optimizer": disc_opt},
                      checkpoint_meta={**p.checkpoint_meta(seed), "reward": reward_meta},
                      # D's policy batch is read from the storage (DiscriminatorUpdate)
                      update_keys=half_keys(loss, loss.tensor_keys.policy))
    trainer.reward_loss, trainer.reward_meta = loss, reward_meta
    return trainer


# ---------------------------------------------------------------------------- reward artifact
class LearnedRewardNet(torch.nn.Module):
    """r_psi(s) or r_psi(s, a) of a trained AIRL discriminator, as a transition -> reward map."""

    def __init__(self, disc: AIRLDiscriminator, obs_key: str = "observation"):
        super().__init__()
        self.disc, self.obs_key = disc, obs_key

    def forward(self, td):
        obs, act = td.get(self.obs_key), td.get("action")
        act = self.disc.inputs(obs, act, obs)[1]
        return self.disc.g(obs, act)


def save_reward_artifact(path, trainer: Trainer) -> None:
    """Weights of g and h, reward input kind, observation layout (incl. the absorbing indicator)
    and gamma: everything needed to use r_psi in another env."""
    loss = trainer.reward_loss
    if not isinstance(loss, AIRLLoss):
        raise ValueError("only AIRL learns a reward that transfers; DAC's D is a classifier")
    save_checkpoint(path, {"kind": "reward", **trainer.reward_meta,
                           "reward_input": loss.discriminator.reward_input,
                           "discriminator": loss.discriminator.state_dict()}, keep_previous=False)


def load_reward_artifact(path, env=None) -> LearnedRewardNet:
    state = load_checkpoint(path)
    if state.get("kind") != "reward":
        raise ValueError(f"{path} is not a reward artifact (kind={state.get('kind')!r})")
    dcfg = discriminator_config(state["discriminator_config"])
    disc = AIRLDiscriminator(state["obs_dim"], state["act_dim"], state["gamma"],
                             state["reward_input"], dcfg.hidden, dcfg.activation,
                             absorbing=state["absorbing"], normalize_obs=dcfg.normalize_obs)
    disc.load_state_dict(state["discriminator"])
    net = LearnedRewardNet(disc)
    net.metadata = {k: v for k, v in state.items() if k != "discriminator"}
    if env is not None:
        check_reward_fits(net, path, env)
    return net


def check_reward_fits(net: LearnedRewardNet, path, env) -> None:
    """Raise unless ``env``'s observation and action sizes are those the reward was learned on."""
    m = net.metadata
    obs_dim, act_dim = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    if (obs_dim, act_dim) != (m["obs_dim"], m["act_dim"]):
        hint = (" (the reward was learned with absorbing states: add AbsorbingState to the "
                "target env)" if m["absorbing"] and obs_dim + 1 == m["obs_dim"] else "")
        raise ValueError(f"reward artifact {path} was learned on {m['env_id']} with "
                         f"observation dim {m['obs_dim']} and action dim {m['act_dim']}; "
                         f"this env has {obs_dim} and {act_dim}{hint}")


def train_imitation(cfg: Mapping) -> dict:
    """Run off-policy AIRL or DAC for each seed of ``cfg``; save each run's reward artifact."""
    import json

    from airl_torchrl.experiment import command_line, prepare_run_dir, seeds_of, to_dict

    cfg = to_dict(cfg)
    check_imitation_config(cfg)  # fail early on a bad config, before the run folder is made
    run_dir = prepare_run_dir(cfg["run_dir"], flag(cfg, "overwrite", False),
                              flag(cfg, "resume", False))
    results = []
    for seed in seeds_of(cfg):
        trainer = build_imitation_run(cfg, seed, run_dir / f"seed_{seed}")
        final = trainer.fit(resume=flag(cfg, "resume", False))
        save_policy(run_dir / f"seed_{seed}" / "policy.pt", trainer.agent, cfg["env"]["id"],
                    trainer.env, seed=seed, eval_return=final["return"],
                    env_steps=trainer.env_steps, command=command_line(),
                    absorbing=trainer.reward_meta["absorbing"])
        if cfg["discriminator"].get("method", "airl") == "airl":
            save_reward_artifact(run_dir / f"seed_{seed}" / "reward.pt", trainer)
        results.append({"seed": seed, **{k: final[k] for k in final if k.startswith("return")},
                        "env_steps": trainer.env_steps, "steps_per_second": trainer.steps_per_second})
        trainer.logger.close()
        print(f"[imitation] {cfg['env']['id']} seed {seed}: true return {final['return']:.2f}, "
              f"learned-reward return {final.get('return_learned', float('nan')):.2f} "
              f"({trainer.progress_note()})")
    summary = {"env_id": cfg["env"]["id"], "seeds": results, "command": command_line(), "config": cfg}
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary
