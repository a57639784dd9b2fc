"""Off-policy AIRL and DAC as a composition (thesis chapter 3):

    env (+ AbsorbingState)  ->  Collector  ->  replay buffer (+ LearnedReward(discriminator))
    expert buffer (wrapped the same way)   ->  AIRLLoss / DACLoss  ->  discriminator phase
    TorchRL SACLoss / TD3Loss on the relabeled batches          ->  generator phase

run by the one training loop with the ``episode`` schedule (Algorithm 1) or the ``step``
schedule (DAC). The learned reward is saved as an artifact loadable on its own.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import asdict
from pathlib import Path

import torch
from tensordict import unravel_key
from tensordict.nn import ProbabilisticTensorDictModule

from airl_torchrl.agents import AgentConfig, save_policy, set_fused
from airl_torchrl.artifacts import demos_path
from airl_torchrl.configs import Demos, ImitationRunConfig, as_dict, parse_config
from airl_torchrl.data import (Demonstrations, load_demonstrations, make_replay_buffer,
                               subsampled_view)
from airl_torchrl.discriminator import DiscriminatorConfig, DiscriminatorUpdate
from airl_torchrl.envs import make_env
from airl_torchrl.io import load_checkpoint, save_checkpoint
from airl_torchrl.modules import AIRLDiscriminator, DACDiscriminator
from airl_torchrl.objectives import AIRLLoss, DACLoss, FastSACLoss
from airl_torchrl.trainer import Trainer
from airl_torchrl.transforms import (AbsorbingState, DemoStartStates, LearnedReward,
                                     wrap_absorbing_demonstrations)
from airl_torchrl.transforms.absorbing import absorbing_indicator


def load_expert_data(demos: Demos, env_id: str, absorbing: bool) -> Demonstrations:
    """Load the demonstrations (shipped ones by default), keep ``n_trajectories``, subsample them
    as DAC does (``demos.subsample``) and wrap them with absorbing states when the learner uses
    them."""
    path = demos.path or demos_path(env_id)
    loaded = load_demonstrations(path, env=make_env(env_id))
    if loaded.metadata.get("env_id") not in (None, env_id):
        raise ValueError(f"demonstrations {path} are of {loaded.metadata['env_id']!r}, "
                         f"the learner's env is {env_id!r}")
    n = demos.n_trajectories
    data = loaded.data.to_tensordict()  # an in-memory copy of the memory-mapped data
    if n is not None:
        available = int(data["episode"].max()) + 1
        if not 1 <= n <= available:
            raise ValueError(f"demos.n_trajectories must be in [1, {available}], got {n}")
        data = data[data["episode"] < n]
    meta = dict(loaded.metadata)
    if demos.subsample > 1:  # DAC's view: its absorbing weights are 1/(the overall subsampling)
        data = subsampled_view(data, demos.subsample)
        meta["subsample"] = int(meta.get("subsample", 1)) * demos.subsample
        meta["num_transitions"] = int(data.shape[0])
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


def expert_obs_norm(agent: AgentConfig, expert, absorbing: bool) -> AgentConfig:
    """``agent.obs_norm=expert``: ``agent`` with obs_loc / obs_scale set to the expert's state
    mean and std (unless given); otherwise unchanged. ``expert``: the demonstrations, or a
    function that loads them (called only when needed)."""
    if agent.obs_norm != "expert" or agent.obs_loc is not None:
        return agent
    loc, scale = expert_state_stats(expert if isinstance(expert, Demonstrations) else expert(),
                                    absorbing)
    return dataclasses.replace(agent, obs_loc=tuple(loc.tolist()), obs_scale=tuple(scale.tolist()))


def demo_starts(demos: Demos, expert: Demonstrations, absorbing: bool, seed: int) -> list:
    """``demos.start_prob`` > 0: a ``DemoStartStates`` that starts that share of the training
    episodes from the demonstrations' (real, not absorbing) states; else nothing. ``seed``
    seeds its draws (a batched env's envs each get their own)."""
    if demos.start_prob == 0.0:
        return []
    obs = real_observations(expert, absorbing)
    if absorbing:
        obs = obs[:, :-1]  # the env's own observation, without the indicator
    return [DemoStartStates(obs, demos.start_prob,
                            generator=torch.Generator().manual_seed(seed + 20_000))]


def half_keys(loss, half) -> list:
    """The keys a discriminator loss reads of one half (``"expert"`` or ``"policy"``, or a nested
    key) of its batch, without the half's prefix."""
    prefix = unravel_key(half)
    prefix = prefix if isinstance(prefix, tuple) else (prefix,)
    return [k[len(prefix):] for k in map(unravel_key, loss.in_keys)
            if isinstance(k, tuple) and k[:len(prefix)] == prefix]


def record_log_prob(policy: torch.nn.Module, key) -> None:
    """Make the collecting ``policy`` write the log-density of each action it samples under
    ``key``, which must be its log-prob key. (A SAC agent collects with its evaluation actor,
    which then writes it in evaluation too, unused.)"""
    modules = [m for m in policy.modules() if isinstance(m, ProbabilisticTensorDictModule)]
    if not modules:
        raise ValueError("discriminator.behaviour_log_prob needs a stochastic generator (SAC) "
                         "whose actor samples its actions")
    for m in modules:
        if unravel_key(m.log_prob_key) != unravel_key(key):
            raise ValueError(f"the actor writes its log-prob to {m.log_prob_key}, the loss reads "
                             f"{key}: set_keys(log_prob=...) to match")
        m.return_log_prob = True


def build_imitation_run(cfg: ImitationRunConfig, seed: int, run_dir: str | Path) -> Trainer:
    """One seed of off-policy AIRL or DAC as a :class:`~airl_torchrl.trainer.Trainer`."""
    from airl_torchrl.experiment import build_run_parts

    cfg = parse_config(ImitationRunConfig, cfg)
    absorbing, dcfg, env_id = cfg.absorbing, cfg.discriminator, cfg.env.id
    expert = load_expert_data(cfg.demos, env_id, absorbing)
    cfg = dataclasses.replace(cfg, agent=expert_obs_norm(cfg.agent, expert, absorbing))
    indicator = lambda i: [AbsorbingState()] if absorbing else []  # noqa: E731  (fresh per env)
    p = build_run_parts(cfg, seed, run_dir, eval_env_transforms=indicator,  # the env's start
                        env_transforms=lambda i: [*demo_starts(cfg.demos, expert, absorbing,
                                                               seed + 100_000 * i), *indicator(i)])
    env, agent, device = p.env, p.agent, cfg.env.device
    expert.check_env(p.eval_env)
    obs_dim = p.eval_env.observation_spec[p.agent_cfg.obs_key].shape[-1]
    act_spec = p.eval_env.action_spec_unbatched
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
                        gp_weight=dcfg.gp_weight, gp_center=dcfg.gp_center,
                        behaviour_log_prob=dcfg.behaviour_log_prob,
                        action_low=act_spec.space.low, action_high=act_spec.space.high,
                        policy_log_prob=fast_log_prob)
    else:
        disc = DACDiscriminator(obs_dim, act_dim, dcfg.hidden, dcfg.activation, absorbing=absorbing)
        loss = DACLoss(disc, gp_weight=dcfg.gp_weight, gp_center=dcfg.gp_center)
    loss.to(device)
    fused = p.agent_cfg.fused_optimizer
    disc_opt = torch.optim.Adam(disc.parameters(), lr=dcfg.lr, fused=fused or None)
    disc_opt.register_load_state_dict_post_hook(lambda opt: set_fused(opt, fused))  # on resume
    # the generator's buffer relabels every sampled batch with the current discriminator
    tcfg = p.trainer_cfg
    replay_buffer = make_replay_buffer(tcfg.buffer_size, tcfg.batch_size, device)
    # the relabeling runs on every sampled batch, of one size: compiled with D, one graph
    reward_fn = torch.compile(loss.reward, dynamic=False) if dcfg.compile else loss.reward
    replay_buffer.append_transform(LearnedReward(reward_fn))
    # only what D reads of the expert's transitions (and the absorbing states' weights)
    expert_buffer = expert.replay_buffer(
        dcfg.batch_size, device=device,
        keys=[*half_keys(loss, loss.tensor_keys.expert), loss.tensor_keys.weight])
    disc_update = DiscriminatorUpdate(loss, disc_opt, expert_buffer, replay_buffer, dcfg.batch_size,
                                      dcfg.policy_window, dcfg.max_updates, dcfg.compile)
    phases = [("discriminator", disc_update),
              ("agent", lambda: agent.update(replay_buffer.sample()))]
    reward_meta = {"env_id": p.env_id, "method": dcfg.method, "absorbing": absorbing,
                   "gamma": p.agent_cfg.gamma, "discriminator_config": asdict(dcfg),
                   "obs_dim": obs_dim, "act_dim": act_dim}
    # behaviour_log_prob: the collecting actor writes log pi of each action it samples
    log_prob_key = loss.tensor_keys.log_prob if dcfg.behaviour_log_prob else None
    if log_prob_key is not None:
        record_log_prob(agent.policy_explore, log_prob_key)
    trainer = Trainer(tcfg, env, p.eval_env, agent, run_dir, logger=p.logger,
                      replay_buffer=replay_buffer, phases=phases,
                      extra_eval_rewards={"learned": loss.reward},
                      extra_state={"discriminator": disc, "discriminator_optimizer": disc_opt},
                      checkpoint_meta={**p.checkpoint_meta(
                          seed, discriminator=asdict(dcfg), demos=asdict(cfg.demos),
                          absorbing=absorbing), "reward": reward_meta},
                      warmup_log_prob_key=log_prob_key)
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
    dcfg = parse_config(DiscriminatorConfig, state["discriminator_config"], "discriminator.")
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


def train_imitation(cfg) -> dict:
    """Run off-policy AIRL or DAC for each seed of ``cfg``; save each run's policy and, for
    AIRL, its reward artifact. Returns the summary it writes to ``summary.json``."""
    from airl_torchrl.experiment import command_line, fit, job_config, run_seeds
    from airl_torchrl.run_dir import own, prepare_run_dir

    cfg = parse_config(ImitationRunConfig, job_config(cfg))  # checked before the folder is made
    load_expert_data(cfg.demos, cfg.env.id, cfg.absorbing)  # demonstrations that fit the env
    run_dir = prepare_run_dir(cfg.run_dir, cfg.overwrite, cfg.resume)
    env_id = cfg.env.id

    def one_seed(seed: int, seed_dir: Path) -> dict:
        trainer = build_imitation_run(cfg, seed, seed_dir)
        final = fit(trainer, cfg.resume)
        save_policy(seed_dir / "policy.pt", trainer.agent, env_id, trainer.eval_env, seed=seed,
                    eval_return=final["return"], env_steps=trainer.env_steps,
                    command=command_line(), absorbing=trainer.reward_meta["absorbing"])
        if cfg.discriminator.method == "airl":
            save_reward_artifact(seed_dir / "reward.pt", trainer)
        learned = final.get("return_learned", float("nan"))
        return {**{k: final[k] for k in final if k.startswith("return")},
                "env_steps": trainer.env_steps, "steps_per_second": trainer.steps_per_second,
                "line": f"true return {final['return']:.2f}, learned-reward return "
                        f"{learned:.2f} ({trainer.progress_note()})"}

    results = run_seeds(cfg, run_dir, one_seed, "imitation")
    summary = {"env_id": env_id, "seeds": results, "command": command_line(),
               "config": as_dict(cfg)}
    own(run_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return summary
