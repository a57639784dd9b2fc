"""Off-policy RL agents (SAC, TD3, DDPG) composed from TorchRL's losses.

An :class:`OffPolicyAgent` holds a TorchRL loss, its optimizers (one per parameter group, each
with its own update period: TD3's delayed actor), a :class:`~torchrl.objectives.SoftUpdate` for
the target networks, an exploration policy for data collection and a deterministic one for
evaluation. :func:`make_agent` builds one from a config; every recipe uses it. With
``compile`` the loss' forward and backward are one ``torch.compile``d graph.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.envs import EnvBase
from torchrl.objectives import DDPGLoss, LossModule, SACLoss, SoftUpdate, TD3Loss, ValueEstimators

from airl_torchrl.guard import check_all_finite, check_finite, norm_of, optimizer_params
from airl_torchrl.guard import check_losses_and_grads
from airl_torchrl.modules.mcp import COMPOSITIONS
from airl_torchrl.modules.networks import (
    ACTIVATIONS,
    ObsNorm,
    layer_widths,
    make_deterministic_actor,
    make_gaussian_exploration,
    make_qvalue,
    make_tanh_gaussian_actor,
)
from airl_torchrl.transforms.absorbing import has_absorbing_state

ALGORITHMS = ("sac", "td3", "ddpg")
LOSS_FUNCTIONS = ("l2", "l1", "smooth_l1")  # the critics' distance (torchrl's distance_loss)


@dataclass
class OptimGroup:
    """Parameters trained by the sum of ``loss_keys``, stepped every ``every`` updates."""

    name: str
    optimizer: torch.optim.Optimizer
    loss_keys: Sequence[str]
    every: int = 1


@dataclass
class AgentConfig:
    algorithm: str = "sac"
    gamma: float = 0.99
    lr: float = 3e-4
    tau: float = 0.005
    hidden: tuple[int, ...] = (256, 256)
    activation: str = "relu"
    # SAC: fixed temperature (thesis: 0.2) or learned with target entropy -|A| ("auto") or a
    # given one; min_alpha floors the learned temperature (None: no floor)
    alpha: float = 0.2
    learn_alpha: bool = True
    alpha_lr: float = 3e-4
    target_entropy: float | str = "auto"
    min_alpha: float | None = None
    # optional linear schedule of the target entropy: from target_entropy to target_entropy_final
    # between generator updates target_entropy_anneal = (begin, end) (None: constant)
    target_entropy_final: float | str | None = None
    target_entropy_anneal: tuple[int, int] | None = None
    # optional linear schedule of the actor's and critics' learning rate: from lr to lr_final
    # between generator updates lr_anneal = (begin, end) (None: constant; e.g. to quiet the
    # generator once a frozen learned reward no longer moves)
    lr_final: float | None = None
    lr_anneal: tuple[int, int] | None = None
    # Every `actor_every` critic updates, one actor update (thesis' SAC in AIRL: 2). None: the
    # algorithm's own, TD3's delayed policy update of 2 [37], every update for SAC and DDPG
    actor_every: int | None = None
    # TD3 target-policy smoothing and the exploration noise of TD3/DDPG (fractions of max action)
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    exploration_noise: float = 0.1
    loss_function: str = "l2"
    obs_key: str = "observation"
    # fixed normalisation of the actor's and critics' observation input, (s - obs_loc) / obs_scale
    # (None: raw s; absorbing states pass unchanged). obs_norm="expert": the imitation recipes
    # set obs_loc / obs_scale to the expert demonstrations' state mean and std
    obs_norm: str | None = None
    obs_loc: tuple[float, ...] | None = None
    obs_scale: tuple[float, ...] | None = None
    # chapter 5: SAC's actor as a Multiplicative Compositional Policy ("gaussian" | "mcp")
    actor: str = "gaussian"
    mcp_primitives: int = 8
    mcp_composition: str = "precision"
    # chapter 4: doubly-robust critic target for DDPG/TD3 (None | "advantage" | "q_only")
    doubly_robust: str | None = None
    dr_hidden: tuple[int, ...] = (400, 400, 300)
    dr_v_hat_target: str = "q_hat"  # "q_hat": V_hat(s) <- Q_hat'(s, pi'(s)); "td": the thesis'
    # speed (docs/concepts/performance.md): torch.compile the loss' forward + backward (the first
    # updates compile, ~20-60 s on a CPU); fused Adam kernels
    compile: bool = False
    fused_optimizer: bool = True
    # SAC's loss: "fast" (FastSACLoss: SACLoss' parameters, keys and losses, a hand-written
    # forward; Gaussian actor only, the MCP actor always uses SACLoss) or "torchrl" (SACLoss)
    sac_loss: str = "fast"

    @property
    def actor_period(self) -> int:
        """Critic updates per actor update: ``actor_every``, or the algorithm's own (None)."""
        if self.actor_every is not None:
            return self.actor_every
        return 2 if self.algorithm == "td3" else 1

    @property
    def uses_fast_sac_loss(self) -> bool:
        """SAC with the Gaussian actor and ``sac_loss='fast'`` (the MCP actor keeps SACLoss)."""
        return self.algorithm == "sac" and self.sac_loss == "fast" and self.actor == "gaussian"

    def _check_schedule(self, final_name: str, anneal_name: str) -> bool:
        """Check a (final value, anneal=(begin, end)) pair of options; True when it is set."""
        final, anneal = getattr(self, final_name), getattr(self, anneal_name)
        if (final is None) != (anneal is None):
            raise ValueError(f"{final_name} and {anneal_name}=(begin, end) go together, "
                             f"got {final!r} and {anneal!r}")
        if anneal is not None and (len(tuple(anneal)) != 2 or not 0 <= anneal[0] <= anneal[1]):
            raise ValueError(f"{anneal_name} must be (begin, end) generator updates with "
                             f"0 <= begin <= end, got {anneal!r}")
        return final is not None

    def __post_init__(self):
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {self.algorithm!r}; choose from {ALGORITHMS}")
        for name in ("lr", "alpha_lr", "tau"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if not 0 <= self.gamma < 1:
            raise ValueError(f"gamma must be in [0, 1), got {self.gamma}")
        if not self.tau <= 1:  # the soft update's fraction: theta' += tau (theta - theta')
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")
        if not self.alpha > 0:  # SAC's temperature, learned as log alpha
            raise ValueError(f"alpha must be positive (learn_alpha=false keeps it fixed), got {self.alpha}")
        for name, known in (("activation", tuple(ACTIVATIONS)), ("mcp_composition", COMPOSITIONS),
                            ("loss_function", LOSS_FUNCTIONS)):
            if getattr(self, name) not in known:
                raise ValueError(f"{name} must be one of {known}, got {getattr(self, name)!r}")
        self.hidden = layer_widths("hidden", self.hidden)
        self.dr_hidden = layer_widths("dr_hidden", self.dr_hidden)
        if self.actor_every is not None and self.actor_every < 1:
            raise ValueError(f"actor_every must be null or >= 1, got {self.actor_every}")
        if self.target_entropy != "auto" and not isinstance(self.target_entropy, (int, float)):
            raise ValueError(f"target_entropy must be 'auto' or a number, got {self.target_entropy!r}")
        if self._check_schedule("target_entropy_final", "target_entropy_anneal"):
            if self.target_entropy_final != "auto" and not isinstance(self.target_entropy_final,
                                                                     (int, float)):
                raise ValueError("target_entropy_final must be 'auto' or a number, "
                                 f"got {self.target_entropy_final!r}")
            if not (self.algorithm == "sac" and self.learn_alpha):
                raise ValueError("a target-entropy schedule needs SAC with a learned temperature")
        if self._check_schedule("lr_final", "lr_anneal") and not self.lr_final > 0:
            raise ValueError(f"lr_final must be positive, got {self.lr_final}")
        if self.min_alpha is not None and not 0 < self.min_alpha <= self.alpha:
            raise ValueError(f"min_alpha must be in (0, alpha={self.alpha}], got {self.min_alpha}")
        if self.obs_norm not in (None, "expert"):
            raise ValueError(f"obs_norm must be None or 'expert', got {self.obs_norm!r}")
        if (self.obs_loc is None) != (self.obs_scale is None):
            raise ValueError("obs_loc and obs_scale go together, got "
                             f"{self.obs_loc!r} and {self.obs_scale!r}")
        if self.obs_loc is not None:
            self.obs_loc = tuple(float(v) for v in self.obs_loc)
            self.obs_scale = tuple(float(v) for v in self.obs_scale)
            if len(self.obs_loc) != len(self.obs_scale):
                raise ValueError(f"obs_loc has {len(self.obs_loc)} entries, obs_scale "
                                 f"{len(self.obs_scale)}")
            if not all(v > 0 for v in self.obs_scale):
                raise ValueError(f"obs_scale must be positive, got {self.obs_scale}")
        if self.sac_loss not in ("torchrl", "fast"):
            raise ValueError(f"sac_loss must be 'torchrl' or 'fast', got {self.sac_loss!r}")
        if self.actor not in ("gaussian", "mcp"):
            raise ValueError(f"actor must be 'gaussian' or 'mcp', got {self.actor!r}")
        if self.actor == "mcp":
            if self.algorithm != "sac":
                raise ValueError("the MCP actor is a stochastic (SAC) actor")
            if int(self.mcp_primitives) < 1:
                raise ValueError(f"the MCP actor needs k >= 1 primitives, got k={self.mcp_primitives}")
        if self.doubly_robust is not None:
            from airl_torchrl.objectives.doubly_robust import VARIANTS

            if self.algorithm == "sac":
                raise ValueError("the doubly-robust critic is for the deterministic DDPG and TD3")
            if self.doubly_robust not in VARIANTS:
                raise ValueError(f"doubly_robust must be one of {VARIANTS} or None, "
                                 f"got {self.doubly_robust!r}")


class OffPolicyAgent(nn.Module):
    def __init__(self, loss: LossModule, groups: Sequence[OptimGroup], target_updater: SoftUpdate,
                 policy_explore: nn.Module, policy_eval: nn.Module, target_every: int = 1,
                 config: AgentConfig | None = None, critic_target_augmenter=None,
                 target_entropy_schedule: tuple[int, int, float, float] | None = None,
                 lr_schedule: tuple[int, int, float, float] | None = None):
        super().__init__()
        # called on each batch before the loss: trains its own networks and returns the batch
        # the critic target is computed from (chapter 4's doubly-robust control variate)
        self.critic_target_augmenter = critic_target_augmenter
        self.loss = loss
        self.groups = list(groups)
        self.target_updater = target_updater
        self.policy_explore = policy_explore
        self.policy_eval = policy_eval
        self.target_every = target_every
        self.config = config
        self.num_updates = 0
        # (begin, end, start value, final value) of a linear target-entropy schedule, or None
        self.target_entropy_schedule = target_entropy_schedule
        # the same for the learning rate of the actor and critic groups (not the temperature's)
        self.lr_schedule = lr_schedule
        self._forward_backward = self._forward_backward_eager
        if config is not None and config.compile:
            # a fresh batch each call and static shapes: no recompiles after the first updates
            # (one graph per set of due loss keys, e.g. TD3's critic-only and critic+actor steps)
            self._forward_backward = torch.compile(self._forward_backward_eager, dynamic=False)

    def _forward_backward_eager(self, batch: TensorDictBase, keys: tuple[str, ...]) -> TensorDictBase:
        losses = self.loss(batch)
        sum(losses[k] for k in keys).backward()
        return losses.detach()

    def update(self, batch: TensorDictBase) -> TensorDictBase:
        """One gradient step of every due parameter group on ``batch``; returns detached losses.
        A non-finite loss or gradient of the agent's own groups stops it before any of their
        optimizer steps (the doubly-robust augmenter, when there is one, has stepped by then)."""
        name, step = type(self.loss).__name__, self.num_updates
        check_finite("reward", batch.get(("next", "reward")), name, step)
        aux = None
        if self.critic_target_augmenter is not None:
            batch, aux = self.critic_target_augmenter(batch)
        if self.target_entropy_schedule is not None:
            self.loss.target_entropy.fill_(self.scheduled_target_entropy())
        if self.lr_schedule is not None:
            # set every update: a resumed run's optimizers carry the lr they were saved with
            lr = self.scheduled_lr()
            for g in self.groups:
                if g.name in ("actor", "critic"):
                    for group in g.optimizer.param_groups:
                        group["lr"] = lr
        due = [g for g in self.groups if self.num_updates % g.every == 0]
        keys = tuple(k for g in due for k in g.loss_keys)
        for g in self.groups:
            g.optimizer.zero_grad(set_to_none=True)
        losses = self._forward_backward(batch, keys)
        # one host sync for all losses and gradient norms, one for all parameters
        check_losses_and_grads({k: losses[k] for k in keys}, self._params_of(due), name, step)
        for g in due:
            g.optimizer.step()
        check_all_finite({f"parameter of {g.name}": norm_of(optimizer_params(g.optimizer))
                          for g in due}, name, step, state_is_good=False)
        if self.num_updates % self.target_every == 0:
            self.target_updater.step()
        self.num_updates += 1
        return losses.update(aux) if aux is not None else losses

    @staticmethod
    def _params_of(groups) -> dict:
        return {g.name: optimizer_params(g.optimizer) for g in groups}

    def scheduled_target_entropy(self) -> float:
        """The target entropy of the schedule at the current update (linear from begin to end)."""
        return linear_schedule(self.num_updates, *self.target_entropy_schedule)

    def scheduled_lr(self) -> float:
        """The actor's and critics' learning rate of the schedule at the current update."""
        return linear_schedule(self.num_updates, *self.lr_schedule)

    @torch.no_grad()
    def critic_estimate(self, td: TensorDictBase) -> torch.Tensor:
        """Q(s, a) of the (first) critic for the transitions in ``td``."""
        loss = self.loss
        if isinstance(loss, DDPGLoss):
            net, params = loss.value_network, loss.value_network_params
        else:  # SAC and TD3 hold the twin critics' parameters stacked
            net, params = loss.qvalue_network, loss.qvalue_network_params[0]
        with params.to_module(net):
            out = net(td.select(*net.in_keys).clone())
        return out.get(net.out_keys[0])

    # checkpointing: networks (held by the loss, incl. targets), optimizers, counter
    def state_dict_full(self) -> dict:
        state = {"loss": self.loss.state_dict(),
                 "optimizers": {g.name: g.optimizer.state_dict() for g in self.groups},
                 "num_updates": self.num_updates}
        if self.critic_target_augmenter is not None:
            state["critic_target_augmenter"] = self.critic_target_augmenter.state_dict()
        return state

    def load_state_dict_full(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        for g in self.groups:
            g.optimizer.load_state_dict(state["optimizers"][g.name])
            if self.config is not None:  # the saved groups carry the old run's setting
                set_fused(g.optimizer, self.config.fused_optimizer)
        self.num_updates = int(state["num_updates"])
        if self.critic_target_augmenter is not None:
            self.critic_target_augmenter.load_state_dict(state["critic_target_augmenter"])


def linear_schedule(step: int, begin: int, end: int, start: float, final: float) -> float:
    """``start`` until ``begin``, linear to ``final`` at ``end``, then held."""
    frac = 1.0 if step >= end else max(step - begin, 0) / max(end - begin, 1)
    return start + (final - start) * frac


def set_fused(optimizer: torch.optim.Optimizer, fused: bool) -> None:
    """Apply the configured fused-kernel setting (a loaded state dict carries the saving run's)."""
    for group in optimizer.param_groups:
        group["fused"] = fused or None


def _params(tdparams) -> list[nn.Parameter]:
    """The trainable entries (not buffers such as an ObsNorm's loc and scale)."""
    return [p for p in tdparams.flatten_keys().values() if isinstance(p, nn.Parameter)]


def make_obs_norm(env: EnvBase, cfg: AgentConfig, device: torch.device | str = "cpu") -> ObsNorm | None:
    """The networks' input normalisation of ``cfg`` (None for raw inputs), checked against the
    env's observation size; absorbing states pass unchanged when ``env`` has the indicator."""
    if cfg.obs_loc is None:
        if cfg.obs_norm == "expert":
            raise ValueError("agent.obs_norm='expert' takes the expert demonstrations' state "
                             "statistics, which the imitation recipes (AIRL, DAC) fill in; "
                             "elsewhere give agent.obs_loc and agent.obs_scale")
        return None
    n_obs = int(env.observation_spec[cfg.obs_key].shape[-1])
    if len(cfg.obs_loc) != n_obs:
        raise ValueError(f"agent.obs_loc/obs_scale have {len(cfg.obs_loc)} entries, the env's "
                         f"{cfg.obs_key!r} has {n_obs}")
    return ObsNorm(cfg.obs_loc, cfg.obs_scale, absorbing=has_absorbing_state(env)).to(device)


def make_actor(env: EnvBase, cfg: AgentConfig, device: torch.device | str = "cpu") -> nn.Module:
    """SAC's tanh-Gaussian actor, or TD3/DDPG's deterministic actor, sized by ``env``'s specs."""
    obs_spec, act_spec = env.observation_spec[cfg.obs_key], env.action_spec_unbatched.to(device)
    kw = dict(hidden=cfg.hidden, activation=cfg.activation, obs_key=cfg.obs_key, device=device,
              obs_norm=make_obs_norm(env, cfg, device))
    if cfg.algorithm == "sac" and cfg.actor == "mcp":
        from airl_torchrl.modules.mcp import make_mcp_actor

        return make_mcp_actor(obs_spec, act_spec, cfg.mcp_primitives, trunk=cfg.hidden,
                              gating=cfg.hidden, composition=cfg.mcp_composition,
                              obs_key=cfg.obs_key, obs_norm=kw["obs_norm"]).to(device)
    if cfg.algorithm == "sac":
        return make_tanh_gaussian_actor(obs_spec, act_spec, **kw)
    return make_deterministic_actor(obs_spec, act_spec, **kw)


def make_agent(env: EnvBase, cfg: AgentConfig, device: torch.device | str = "cpu") -> OffPolicyAgent:
    """Build SAC, TD3 or DDPG for ``env`` (its specs fix the network sizes)."""
    obs_spec = env.observation_spec[cfg.obs_key]
    act_spec = env.action_spec_unbatched.to(device)
    kw = dict(hidden=cfg.hidden, activation=cfg.activation, obs_key=cfg.obs_key, device=device,
              obs_norm=make_obs_norm(env, cfg, device))
    def adam(params, lr):
        # fused Adam runs on CPU and CUDA in torch >= 2.4; same update as the for-loop Adam
        return torch.optim.Adam(params, lr=lr, fused=cfg.fused_optimizer or None)

    actor = make_actor(env, cfg, device)
    qvalue = make_qvalue(obs_spec, act_spec, **kw)
    if cfg.algorithm == "sac":
        sac_kw = dict(num_qvalue_nets=2, loss_function=cfg.loss_function, alpha_init=cfg.alpha,
                      fixed_alpha=not cfg.learn_alpha, target_entropy=cfg.target_entropy,
                      min_alpha=cfg.min_alpha,
                      action_spec=act_spec, delay_qvalue=True)
        if cfg.uses_fast_sac_loss:
            from airl_torchrl.objectives.sac_fast import FastSACLoss

            loss = FastSACLoss(actor, qvalue, activation=cfg.activation, obs_key=cfg.obs_key,
                               **sac_kw)
        else:
            loss = SACLoss(actor, qvalue, **sac_kw)
        # SACLoss turns target_entropy into a buffer on first access: do it now, not inside a
        # compiled update (a guard on the attribute would recompile once after it)
        loss.target_entropy  # noqa: B018
        # SACLoss stacks its own copies of the Q parameters: optimise what the loss holds.
        groups = [OptimGroup("actor", adam(_params(loss.actor_network_params), lr=cfg.lr),
                             ["loss_actor"], cfg.actor_period),
                  OptimGroup("critic", adam(_params(loss.qvalue_network_params), lr=cfg.lr),
                             ["loss_qvalue"])]
        if cfg.learn_alpha:
            groups.append(OptimGroup("alpha", adam([loss.log_alpha], lr=cfg.alpha_lr),
                                     ["loss_alpha"], cfg.actor_period))
        policy_explore, target_every = actor, 1
    else:
        max_action = float(act_spec.space.high.abs().max())
        if cfg.algorithm == "td3":
            loss = TD3Loss(actor, qvalue, action_spec=act_spec, num_qvalue_nets=2,
                           policy_noise=cfg.policy_noise * max_action,
                           noise_clip=cfg.noise_clip * max_action,
                           loss_function=cfg.loss_function, delay_actor=True, delay_qvalue=True)
            critic_params, critic_key = loss.qvalue_network_params, "loss_qvalue"
            target_every = cfg.actor_period  # TD3 updates targets with the delayed actor
        else:
            loss = DDPGLoss(actor, qvalue, loss_function=cfg.loss_function, delay_actor=True,
                            delay_value=True)
            critic_params, critic_key = loss.value_network_params, "loss_value"
            target_every = 1
        groups = [OptimGroup("actor", adam(_params(loss.actor_network_params), lr=cfg.lr),
                             ["loss_actor"], cfg.actor_period),
                  OptimGroup("critic", adam(_params(critic_params), lr=cfg.lr), [critic_key])]
        policy_explore = make_gaussian_exploration(actor, act_spec, cfg.exploration_noise)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.gamma)
    updater = SoftUpdate(loss, tau=cfg.tau)
    augmenter = None
    if cfg.doubly_robust is not None:
        from airl_torchrl.objectives.doubly_robust import (
            DoublyRobustCritic,
            DoublyRobustUpdate,
            target_policy_of,
        )

        # its own RNG stream: a DR run and a plain run of one seed differ only in the target
        with torch.random.fork_rng():
            torch.manual_seed(torch.initial_seed() + 1)
            dr = DoublyRobustCritic(obs_spec, act_spec, target_policy_of(loss, cfg.obs_key),
                                    cfg.gamma, cfg.doubly_robust, cfg.dr_hidden,
                                    v_hat_target=cfg.dr_v_hat_target).to(device)
        augmenter = DoublyRobustUpdate(dr, lr=cfg.lr, tau=cfg.tau)
    # materialise lazy layers and check the networks run on the env's data
    with torch.no_grad():
        fake = env.fake_tensordict().to(device)
        actor(fake.clone())
    schedule = None
    if cfg.target_entropy_final is not None:
        final = cfg.target_entropy_final
        final = -float(act_spec.shape[-1]) if final == "auto" else float(final)
        begin, end = (int(u) for u in cfg.target_entropy_anneal)
        schedule = (begin, end, float(loss.target_entropy), final)
    lr_schedule = None
    if cfg.lr_final is not None:
        begin, end = (int(u) for u in cfg.lr_anneal)
        lr_schedule = (begin, end, float(cfg.lr), float(cfg.lr_final))
    return OffPolicyAgent(loss, groups, updater, policy_explore, actor, target_every, cfg,
                          critic_target_augmenter=augmenter, target_entropy_schedule=schedule,
                          lr_schedule=lr_schedule)


def agent_config_from_dict(d: dict) -> AgentConfig:
    """An ``AgentConfig`` from a saved config (a checkpoint's or a policy artifact's), checked
    as the ``agent`` section of a recipe is."""
    from airl_torchrl.configs import parse_config

    return parse_config(AgentConfig, d, "agent.")


__all__ = ["AgentConfig", "OffPolicyAgent", "OptimGroup", "make_agent", "agent_config_from_dict",
           "ALGORITHMS"]


# ---------------------------------------------------------------------------- policy artifacts
def save_policy(path, agent: OffPolicyAgent, env_id: str, env: EnvBase, **metadata) -> None:
    """Save the evaluation actor on its own (weights + what is needed to rebuild it)."""
    from dataclasses import asdict

    from airl_torchrl.envs import env_shapes
    from airl_torchrl.io import save_checkpoint

    save_checkpoint(path, {"kind": "policy", "env_id": env_id, "shapes": env_shapes(env),
                           "agent_config": asdict(agent.config),
                           "actor": agent.policy_eval.state_dict(), **metadata},
                    keep_previous=False)


def load_policy(path, env: EnvBase, device: torch.device | str | None = None) -> nn.Module:
    """Rebuild a saved actor for ``env``, on ``device`` (None: the env's, so it can act there);
    raises if the env's shapes differ from the saved ones."""
    from airl_torchrl.envs import env_shapes
    from airl_torchrl.io import load_checkpoint

    if device is None:
        device = env.device if env.device is not None else "cpu"
    state = load_checkpoint(path, map_location=device)
    if state.get("kind") != "policy":
        raise ValueError(f"{path} is not a policy artifact (kind={state.get('kind')!r})")
    saved, actual = {k: tuple(v) for k, v in state["shapes"].items()}, env_shapes(env)
    if saved != actual:
        hint = ""
        if (saved.get("observation", ())[:-1] == actual.get("observation", ())[:-1]
                and saved["observation"][-1:] == (actual["observation"][-1] + 1,)):
            hint = (" (one observation entry more: trained with the absorbing-state indicator; "
                    "wrap the env with AbsorbingState, `evaluate --absorbing`)")
        raise ValueError(f"policy {path} was trained on {state['env_id']} with shapes {saved}; "
                         f"this env has {actual}{hint}")
    actor = make_actor(env, agent_config_from_dict(state["agent_config"]), device)
    actor.load_state_dict(state["actor"])
    actor.metadata = {k: v for k, v in state.items() if k != "actor"}
    return actor
