"""The recipes' configs: one dataclass per section, one per recipe, and their parser.

The dataclasses are the schema and the defaults; hydra's ConfigStore holds them as
``<recipe>_schema`` and each YAML file of this folder starts from its recipe's schema and sets
only what that recipe changes (``defaults: [experts_schema, _self_]``), so the YAML files and the
Python defaults cannot disagree. Hydra checks every override's type against the schema;
:func:`parse_config` then builds the dataclasses, whose own checks run once, at the entry.

    env -> agent -> trainer -> logger         every recipe (RunConfig)
    experts, demos (collection)               ExpertsRunConfig (recipes/ch3_experts.py)
    absorbing, discriminator, demos           ImitationRunConfig (ch3_off_policy_airl.py, ch3_dac.py)
    transfer                                  TransferRunConfig (ch5_transfer.py)
    smoke                                     QuickstartRunConfig (quickstart.py)
    variants, only                            VariantsRunConfig (ch4_doubly_robust.py)
"""
from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from typing import Any, Mapping

from airl_torchrl.agents import AgentConfig
from airl_torchrl.envs import BATCHED, check_env_id
from airl_torchrl.discriminator import DiscriminatorConfig
from airl_torchrl.trainer import TrainerConfig


@dataclass
class EnvConfig:
    id: str = "PointMazeLeft-v0"  # a gymnasium id (KNOWN_ENVS, or any registered one)
    device: str = "cpu"  # where networks, buffers and the env's tensors live (cpu, cuda, ...)
    # > 1: training collects from a TorchRL batched env of this many envs (evaluation: one env)
    num_envs: int = 1
    batched: str = "serial"  # serial (SerialEnv, one process) | parallel (ParallelEnv workers)

    def __post_init__(self):
        check_env_id(self.id)
        check_device(self.device)
        if self.num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {self.num_envs}")
        if self.batched not in BATCHED:
            raise ValueError(f"batched must be one of {BATCHED}, got {self.batched!r}")


@dataclass
class LoggerConfig:
    wandb: bool = True  # offline unless WANDB_MODE says otherwise
    project: str = "airl_torchrl"
    group: str | None = None


@dataclass
class RunConfig:
    """What every recipe has: the env, the agent, the training loop and the logs, per seed."""

    env: EnvConfig = field(default_factory=EnvConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    seeds: list[int] = field(default_factory=lambda: [0])  # one run per seed, in run_dir/seed_<k>
    threads: int = 1  # torch's intra-op threads
    overwrite: bool = False  # replace an existing run in run_dir
    resume: bool = False  # continue a killed run from its last checkpoint (same run_dir)
    run_dir: str = "runs/${env.id}"

    def __post_init__(self):
        if not self.seeds:
            raise ValueError("seeds must list at least one seed, e.g. seeds=[0]")
        fpb = self.trainer.frames_per_batch
        if fpb is not None and fpb % self.env.num_envs:
            raise ValueError(f"trainer.frames_per_batch ({fpb}) must be a multiple of "
                             f"env.num_envs ({self.env.num_envs})")
        if self.threads < 1:
            raise ValueError(f"threads must be a positive integer (torch's intra-op threads), "
                             f"got {self.threads}")


@dataclass
class ExpertsSection:
    n_best: int = 5  # the demonstrations come from the n_best seeds by final return


@dataclass
class DemoCollection:
    n_trajectories: int = 50  # 0: no demonstrations
    subsample: int = 1  # keep every k-th transition (DAC: 4 trajectories every 20 steps)
    deterministic: bool = True  # the experts' mean actions
    seed: int = 12345
    out: str | None = None  # default: ${run_dir}/demos

    def __post_init__(self):
        if self.n_trajectories < 0 or self.subsample < 1:
            raise ValueError(f"n_trajectories must be >= 0 and subsample >= 1, got "
                             f"{self.n_trajectories} and {self.subsample}")


@dataclass
class ExpertsRunConfig(RunConfig):
    """Thesis 3.3.1: an expert per seed, the best ones' demonstrations."""

    experts: ExpertsSection = field(default_factory=ExpertsSection)
    demos: DemoCollection = field(default_factory=DemoCollection)

    def __post_init__(self):
        super().__post_init__()
        if not 1 <= self.experts.n_best <= len(self.seeds):
            raise ValueError(f"experts.n_best must be in [1, {len(self.seeds)}], "
                             f"got {self.experts.n_best}")


@dataclass
class Demos:
    path: str | None = None  # default: the shipped demonstrations of env.id
    n_trajectories: int | None = None  # default: all
    # DAC's view of whole-trajectory demonstrations: every k-th transition of each kept
    # trajectory, from a random offset, the terminal one always (n_trajectories=4 subsample=20)
    subsample: int = 1
    # share of training episodes started from a demonstration state (docs/concepts/imitation.md)
    start_prob: float = 0.0

    def __post_init__(self):
        if not 0.0 <= self.start_prob <= 1.0:
            raise ValueError(f"start_prob must be in [0, 1], got {self.start_prob}")
        if self.subsample < 1:
            raise ValueError(f"subsample must be >= 1, got {self.subsample}")
        if self.n_trajectories is not None and self.n_trajectories < 1:
            raise ValueError(f"n_trajectories must be null or >= 1, got {self.n_trajectories}")


def _airl_agent() -> AgentConfig:
    # thesis 3.2.2: Adam 1e-3 for every network, the actor updated every second critic update
    return AgentConfig(lr=1e-3, alpha_lr=1e-3, actor_every=2)


@dataclass
class ImitationRunConfig(RunConfig):
    """Thesis chapter 3: off-policy AIRL or DAC from demonstrations. Its defaults are the
    thesis' off-policy AIRL: the generator's settings of 3.2.2 and Algorithm 1's schedule
    (after each episode of T steps, T discriminator then T generator updates)."""

    agent: AgentConfig = field(default_factory=_airl_agent)
    trainer: TrainerConfig = field(default_factory=lambda: TrainerConfig(schedule="episode"))
    absorbing: bool = True  # DAC's absorbing states (AbsorbingState)
    discriminator: DiscriminatorConfig = field(default_factory=DiscriminatorConfig)
    demos: Demos = field(default_factory=Demos)

    def __post_init__(self):
        super().__post_init__()
        if self.trainer.eval_critic:
            raise ValueError("trainer.eval_critic: the critic learns the discriminator's reward, "
                             "the Monte-Carlo return is the env's; not comparable")
        if self.discriminator.method == "airl" and self.agent.algorithm != "sac":
            raise ValueError("off-policy AIRL needs a SAC generator (log pi(a|s) enters D); "
                             f"got agent.algorithm={self.agent.algorithm!r}")


INITS = ("scratch", "imitation")


@dataclass
class TransferSection:
    env_id: str = "PointMazeRight-v0"
    reward: str | None = None  # a reward.pt: skip the imitation stage
    policy: str | None = None  # an imitation policy.pt (needed for init=imitation with reward given)
    init: str = "scratch"  # scratch | imitation
    mcp_train: str = "all"  # MCP actor (agent.actor=mcp): all | gating
    reset_gating: bool = False  # the thesis did not load the prior gating function: true
    random_start: bool = False  # thesis 5.3.2: start from states an expert of the target env reaches
    random_start_max_steps: int = 100
    start_policy: str | None = None  # default: the shipped expert of transfer.env_id
    agent: dict[str, Any] = field(default_factory=dict)  # agent overrides for this stage
    # trainer overrides for this stage (null: as in ``trainer``; more with
    # +transfer.trainer.KEY=VALUE): SAC on the transferred reward updates per env step
    trainer: dict[str, Any] = field(default_factory=lambda: {
        "schedule": "step", "total_steps": None, "warmup_steps": None})

    def __post_init__(self):
        check_env_id(self.env_id)
        if self.init not in INITS:
            raise ValueError(f"init must be one of {INITS}, got {self.init!r}")
        if self.mcp_train not in ("all", "gating"):
            raise ValueError(f"mcp_train must be all or gating, got {self.mcp_train!r}")
        if self.random_start_max_steps < 1:
            raise ValueError(f"random_start_max_steps must be >= 1, got {self.random_start_max_steps}")


@dataclass
class TransferRunConfig(ImitationRunConfig):
    """Thesis chapter 5: imitation on env.id (unless transfer.reward is given), then SAC on
    transfer.env_id with the learned reward."""

    transfer: TransferSection = field(default_factory=TransferSection)

    def __post_init__(self):
        super().__post_init__()
        stage = self.stage()  # the transfer stage's agent and trainer, checked now
        t = self.transfer
        if stage.agent.actor != "mcp" and (t.mcp_train != "all" or t.reset_gating):
            raise ValueError("transfer.mcp_train / transfer.reset_gating need an MCP actor "
                             "(agent.actor=mcp)")
        if stage.trainer.eval_critic:
            raise ValueError("trainer.eval_critic: the critic learns the transferred reward, the "
                             "Monte-Carlo return is the env's; not comparable")
        if t.init == "imitation" and t.reward and not t.policy:
            raise ValueError("transfer.init=imitation with a given transfer.reward needs the "
                             "imitation policy too (transfer.policy=...)")

    def stage(self) -> RunConfig:
        """The transfer stage's run: the target env, ``agent`` with ``transfer.agent`` on top and
        ``trainer`` with the non-null entries of ``transfer.trainer`` on top."""
        t = self.transfer
        agent = _replace(self.agent, t.agent, "transfer.agent")
        trainer = _replace(self.trainer, {k: v for k, v in t.trainer.items() if v is not None},
                           "transfer.trainer")
        return RunConfig(env=dataclasses.replace(self.env, id=t.env_id), agent=agent,
                         trainer=trainer, logger=self.logger, seeds=self.seeds,
                         threads=self.threads, overwrite=self.overwrite, resume=self.resume,
                         run_dir=self.run_dir)


@dataclass
class QuickstartRunConfig(TransferRunConfig):
    """The README's main job: transfer at a small budget, with a table and a plot."""

    smoke: bool = False  # a few hundred steps per stage (CI)


@dataclass
class VariantsRunConfig(RunConfig):
    """Chapter 4: every variant (agent overrides) over every seed."""

    variants: dict[str, dict[str, Any]] = field(default_factory=dict)
    only: list[str] | None = None  # a subset of the variants' names

    def __post_init__(self):
        super().__post_init__()
        if self.only:
            unknown = set(self.only) - set(self.variants)
            if unknown:
                raise ValueError(f"only= names unknown variants {sorted(unknown)}; "
                                 f"known: {sorted(self.variants)}")
        for name, over in self.variants.items():  # every variant checked before anything runs
            _replace(self.agent, over or {}, f"variants.{name}")

    def variant_runs(self) -> dict[str, RunConfig]:
        """name -> that variant's run (its agent overrides on top of ``agent``)."""
        names = self.only or list(self.variants)
        return {name: dataclasses.replace(
                    self, agent=_replace(self.agent, self.variants[name] or {}, f"variants.{name}"))
                for name in names}


SCHEMAS = {"run": RunConfig, "experts": ExpertsRunConfig, "imitation": ImitationRunConfig,
           "transfer": TransferRunConfig, "quickstart": QuickstartRunConfig,
           "variants": VariantsRunConfig}


def check_device(device) -> None:
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"device must be a torch device such as cpu or cuda, got {device!r}") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"env.device={device}, but torch.cuda.is_available() is False on this "
                             "machine (no GPU, or a CPU build of torch); use env.device=cpu")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"env.device={device}, but this machine has "
                             f"{torch.cuda.device_count()} CUDA device(s)")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"env.device={device}, but torch.backends.mps.is_available() is False")


# ---------------------------------------------------------------------------- parsing
def _section_types(cls) -> dict[str, type]:
    """The fields of ``cls`` that are config dataclasses themselves."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)
            if dataclasses.is_dataclass(hints[f.name])}


def _prefixed(err: ValueError, cls, where: str) -> ValueError:
    """A dataclass check that names its bare field ("lr must be positive") gets the section
    ("agent.lr must be positive"); any other error is left as it is."""
    first = str(err).split(" ", 1)[0]
    if where and first in {f.name for f in dataclasses.fields(cls)}:
        return ValueError(f"{where}{err}")
    return err


def _build(cls, values: Mapping, where: str = ""):
    sections = _section_types(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"unknown {where.rstrip('.') or 'top-level'} options {unknown}; "
                         f"known: {sorted(known)}")
    kwargs = {k: (_build(sections[k], v, f"{where}{k}.") if k in sections else v)
              for k, v in values.items()}
    try:
        return cls(**kwargs)
    except ValueError as err:
        raise _prefixed(err, cls, where) from None


def _replace(section, overrides: Mapping, where: str):
    """A copy of the dataclass ``section`` with ``overrides`` (checked as a config would be)."""
    values = {**{f.name: getattr(section, f.name) for f in dataclasses.fields(section)},
              **dict(overrides)}
    return parse_config(type(section), values, where=f"{where}.")


def parse_config(cls, cfg, where: str = ""):
    """``cfg`` (hydra's DictConfig, a mapping, or already a ``cls``) as a ``cls``: its values
    type-checked against the schema (OmegaConf's checks) and every section's own checks run.
    Raises ValueError naming the option (``agent.lr must be positive, got -1``)."""
    from omegaconf import DictConfig, OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    if isinstance(cfg, cls):
        return cfg
    if isinstance(cfg, DictConfig):  # hydra's: parsed as the recipe's own schema
        own = OmegaConf.get_type(cfg)
        if isinstance(own, type) and issubclass(own, cls):
            cls = own
    elif isinstance(cfg, Mapping):
        cfg = _plain(cfg)
    try:
        node = OmegaConf.merge(OmegaConf.structured(cls), cfg)
        values = OmegaConf.to_container(node, resolve=True)
    except OmegaConfBaseException as err:
        raise ValueError(config_error(err, where)) from None
    return _build(cls, values, where)


def parse_composed(cfg):
    """A config composed from this folder's YAML files parsed as its own schema (the
    ``*_schema`` its defaults list starts from)."""
    from omegaconf import OmegaConf

    return parse_config(OmegaConf.get_type(cfg), cfg)


def _plain(values):
    """Mappings, sequences, arrays and tensors (``obs_loc=np.zeros(3)``) as plain data."""
    if isinstance(values, Mapping):
        return {k: _plain(v) for k, v in values.items()}
    if hasattr(values, "tolist"):  # numpy arrays and torch tensors
        return values.tolist()
    if isinstance(values, (list, tuple)):
        return [_plain(v) for v in values]
    return values


def config_error(err, where: str = "") -> str:
    """OmegaConf's error as one line naming the option: ``agent.lr: Value 'abc' of type 'str'
    could not be converted to Float``."""
    key = getattr(err, "full_key", None)
    message = str(getattr(err, "msg", None) or err).splitlines()[0]
    return f"{where}{key}: {message}" if key else f"{where}{message}"


def as_dict(cfg) -> dict:
    """A parsed config as plain data (for config.json, wandb and summaries)."""
    return dataclasses.asdict(cfg)


def flat(values: Mapping, prefix: str = "") -> dict[str, Any]:
    """``{"agent": {"lr": 1e-3}}`` as ``{"agent.lr": 1e-3}`` (tuples as lists)."""
    out = {}
    for key, value in values.items():
        if isinstance(value, Mapping) and value:
            out.update(flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = list(value) if isinstance(value, tuple) else value
    return out


def register_schemas() -> None:
    """Put the schemas in hydra's ConfigStore (``<name>_schema``), where the YAML files of
    this folder find them."""
    from hydra.core.config_store import ConfigStore

    store = ConfigStore.instance()
    for name, cls in SCHEMAS.items():
        store.store(name=f"{name}_schema", node=cls)


register_schemas()

__all__ = ["EnvConfig", "LoggerConfig", "RunConfig", "ExpertsRunConfig", "ImitationRunConfig",
           "TransferRunConfig", "QuickstartRunConfig", "VariantsRunConfig", "ExpertsSection",
           "DemoCollection", "Demos", "TransferSection", "parse_config", "parse_composed",
           "config_error", "flat",
           "as_dict", "SCHEMAS"]
