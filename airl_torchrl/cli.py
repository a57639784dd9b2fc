"""``airl-torchrl``: the command-line entry point.

    airl-torchrl quickstart [smoke=true]           the README's main job: AIRL -> transfer, table, plot
    airl-torchrl experts [hydra overrides...]      train experts + collect demonstrations
    airl-torchrl imitate [--config-name dac] [overrides...]   off-policy AIRL (default) or DAC
    airl-torchrl transfer [overrides...]           imitation -> transfer with the learned reward
    airl-torchrl doubly-robust [overrides...]      chapter 4: DDPG / TD3 with and without the DR critic
    airl-torchrl imitate -m seeds=[0],[1],[2] ...  a hydra multirun (sweep) of any of those five
    airl-torchrl demos --env ID --expert PATH ...  collect demonstrations from saved experts
    airl-torchrl evaluate --env ID --policy PATH [--absorbing]   evaluate a saved policy
    airl-torchrl export-policy --checkpoint C --out P   a policy artifact from a checkpoint
    airl-torchrl artifacts                         list the shipped experts and datasets
    airl-torchrl plot --runs LABEL=GLOB ... --out F.png   curves (mean +- std over seeds) + table

Errors in the input (a bad override, config, path or value) print one line and exit with
status 2; set AIRL_TORCHRL_TRACEBACK=1 to see the traceback.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

CONFIG_MODULE = "airl_torchrl.configs"


def config_names() -> list[str]:
    """The configs shipped in ``airl_torchrl/configs`` (one per recipe, plus quickstart)."""
    from importlib.resources import files

    return sorted(p.name[:-5] for p in files(CONFIG_MODULE).iterdir() if p.name.endswith(".yaml"))


def compose(config_name: str, overrides: list[str], needs: str | None = None):
    """The config ``config_name`` with hydra ``overrides``; ``needs``: a section it must have."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module

    if config_name not in config_names():
        raise ValueError(f"unknown config {config_name!r}; choose from {', '.join(config_names())}")
    with initialize_config_module(config_module=CONFIG_MODULE, version_base="1.3"):
        cfg = hydra_compose(config_name=config_name, overrides=overrides)
    if needs is not None and needs not in cfg:
        raise ValueError(f"config {config_name!r} has no {needs!r} section")
    return cfg


# subcommand -> (its default config, "module:entry" it runs, a section the config must have,
# what it prints of the summary)
RECIPES = {
    "experts": ("experts", "airl_torchrl.experiment:train_experts", "experts",
                ("env_id", "experts", "seeds")),
    "imitate": ("off_policy_airl", "airl_torchrl.imitation:train_imitation", "discriminator",
                ("env_id", "seeds")),
    "transfer": ("transfer", "airl_torchrl.transfer:run_transfer", "transfer",
                 ("source", "target", "expert_return_target", "seeds")),
    "quickstart": ("quickstart", "airl_torchrl.quickstart:run_quickstart", "transfer", None),
    "doubly-robust": ("doubly_robust", "airl_torchrl.experiment:train_variants", "variants",
                      ("env_id", "variants")),
}


def _entry(target: str):
    import importlib

    module, name = target.split(":")
    return getattr(importlib.import_module(module), name)


def hydra_main(config_name: str, run):
    """``run`` as a hydra app over the package's configs (``@hydra.main``): what the recipes'
    scripts are, and what ``airl-torchrl <command> -m ...`` runs. Called with a config it runs
    on it directly; called bare it reads hydra's command line (``-m``: a multirun, after
    checking that the chosen launcher's plugin is installed)."""
    import hydra

    @hydra.main(config_path=f"pkg://{CONFIG_MODULE}", config_name=config_name, version_base="1.3")
    def app(cfg):
        return run(cfg)

    def main(cfg=None):
        if cfg is None and any(a in ("-m", "--multirun") for a in sys.argv[1:]):
            try:
                check_launcher(sys.argv[1:])
            except ValueError as err:
                sys.exit(f"error: {err}")
        return app(cfg)

    return main


# hydra/launcher choice -> the plugin it needs (module, package); all are in the sweeps extra
LAUNCHER_PLUGINS = {
    "local": ("hydra_plugins.hydra_joblib_launcher", "hydra-joblib-launcher"),  # the default
    "joblib": ("hydra_plugins.hydra_joblib_launcher", "hydra-joblib-launcher"),
    "slurm": ("hydra_plugins.hydra_submitit_launcher", "hydra-submitit-launcher"),
    "submitit_slurm": ("hydra_plugins.hydra_submitit_launcher", "hydra-submitit-launcher"),
    "submitit_local": ("hydra_plugins.hydra_submitit_launcher", "hydra-submitit-launcher"),
}


def check_launcher(overrides: list[str]) -> None:
    """Raise ValueError naming what to install when the multirun launcher that ``overrides``
    choose (``hydra/launcher=...``; default: ``local``, joblib's processes) is not installed."""
    import importlib.util

    choice = next((o.split("=", 1)[1] for o in overrides if o.startswith("hydra/launcher=")),
                  "local")
    module, package = LAUNCHER_PLUGINS.get(choice, (None, None))
    if module is not None and importlib.util.find_spec(module) is None:
        raise ValueError(f"a multirun (-m) with hydra/launcher={choice} needs {package}: "
                         f"pip install \"airl-torchrl[sweeps]\"")


def _recipe(args) -> int:
    config, target, needs, shown = RECIPES[args.command]
    run = _entry(target)
    if args.multirun:  # hydra's own command line: the launcher runs one job per combination
        name = args.config_name
        check_launcher(args.overrides)
        sys.argv = [f"airl-torchrl {args.command}", "-m", "--config-name", name, *args.overrides]
        hydra_main(name, run)()
        return 0
    cfg = compose(args.config_name, args.overrides, needs=needs)
    if args.print_config:
        from omegaconf import OmegaConf

        print(OmegaConf.to_yaml(cfg, resolve=True), end="")
        return 0
    summary = run(cfg)
    if shown is not None:
        print(json.dumps({"run_dir": summary["config"]["run_dir"], **{k: summary[k] for k in shown}},
                         indent=2, default=str))
    return 0


def _demos(args) -> int:
    from airl_torchrl.experiment import make_demonstrations

    make_demonstrations(args.env, args.expert, args.out, args.n_trajectories, args.subsample,
                        deterministic=not args.stochastic, seed=args.seed,
                        overwrite=args.overwrite)
    return 0


def _make_env(env_id: str, absorbing: bool, **kwargs):
    """The env, with the absorbing-state indicator that imitation (AIRL, DAC) policies read."""
    from airl_torchrl import make_env
    from airl_torchrl.transforms import AbsorbingState

    return make_env(env_id, transforms=[AbsorbingState()] if absorbing else (), **kwargs)


def _evaluate(args) -> int:
    import torch

    from airl_torchrl.agents import load_policy
    from airl_torchrl.evaluation import evaluate
    from airl_torchrl.io import load_checkpoint, require_file

    require_file(args.policy, "--policy")
    absorbing = args.absorbing or bool(load_checkpoint(args.policy).get("absorbing", False))
    env = _make_env(args.env, absorbing, seed=args.seed)
    policy = load_policy(args.policy, env)
    torch.manual_seed(args.seed)  # --stochastic draws its actions from torch's generator
    print(json.dumps(evaluate(env, policy, args.episodes, deterministic=not args.stochastic), indent=2))
    return 0


def _checkpoint_absorbing(state: dict) -> bool:
    """Whether the run's policy reads the absorbing indicator: AIRL / DAC runs say so in their
    reward metadata, transfer runs in their own entry (older ones: their reward artifact's)."""
    if "absorbing" in state:
        return bool(state["absorbing"])
    if "reward" in state:
        return bool(state["reward"].get("absorbing", False))
    if "reward_artifact" in state:
        from airl_torchrl.imitation import load_reward_artifact

        return bool(load_reward_artifact(state["reward_artifact"]).metadata["absorbing"])
    return False


def _export(args) -> int:
    """A trainer checkpoint (e.g. an earlier, better one: checkpoint.pt.prev) -> policy artifact."""
    from airl_torchrl.agents import agent_config_from_dict, make_agent, save_policy
    from airl_torchrl.io import load_checkpoint

    state = load_checkpoint(args.checkpoint)
    if not {"agent", "agent_config", "env_id", "env_steps"} <= set(state):
        raise ValueError(f"--checkpoint {args.checkpoint} is not a trainer checkpoint (a run's "
                         f"checkpoint.pt or .prev): a policy artifact is exported already")
    absorbing = _checkpoint_absorbing(state)
    env = _make_env(state["env_id"], absorbing)
    agent = make_agent(env, agent_config_from_dict(state["agent_config"]))
    agent.load_state_dict_full(state["agent"])
    save_policy(args.out, agent, state["env_id"], env, seed=state.get("seed"), absorbing=absorbing,
                env_steps=state["env_steps"], source_checkpoint=str(args.checkpoint),
                eval_return=state["eval_history"][-1]["return"] if state["eval_history"] else None)
    print(f"exported {state['env_id']} policy at env step {state['env_steps']} -> {args.out}")
    return 0


def _artifacts(args) -> int:
    from airl_torchrl.artifacts import list_artifacts

    print(json.dumps(list_artifacts(), indent=2))
    return 0


def _plot(args) -> int:
    import glob

    from airl_torchrl.plotting import final_table, plot_panels, split_panels

    methods = {}
    for spec in args.runs:
        label, sep, pattern = spec.partition("=")
        paths = sorted(glob.glob(pattern, recursive=True))
        if not sep or not paths:
            raise ValueError(f"--runs wants LABEL=GLOB matching eval.csv files; {spec!r} matched none")
        methods[label] = paths
    panels = split_panels(methods)
    if list(panels) == [""]:  # no env/ prefixes: one panel titled --title
        panels = {args.title: panels[""]}
    hlines: dict[str, dict[str, float]] = {}
    for spec in args.hline or []:
        label, _, value = spec.partition("=")
        panel, _, name = label.rpartition("/")  # env/label: a line in that env's panel only
        if panel and panel not in panels:
            raise ValueError(f"--hline {spec!r}: no panel {panel!r} (panels: {', '.join(panels)})")
        for title in ([panel] if panel else list(panels)):
            hlines.setdefault(title, {})[name] = float(value)
    out = plot_panels(panels, args.out, column=args.column, hlines=hlines)
    table = final_table(methods, args.column, args.reach)
    print(table)
    out.with_suffix(".md").write_text(table + "\n")
    print(f"wrote {out} and {out.with_suffix('.md')}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="airl-torchrl", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    for name, short, what in [
            ("quickstart", "the main job: AIRL -> transfer, with a table and a plot",
             "Off-policy AIRL on PointMazeLeft-v0 from the shipped demonstrations, the learned "
             "reward transferred to PointMazeRight-v0 and SAC retrained with it; prints a "
             "results table and writes a plot into run_dir (smoke=true: a few hundred steps), "
             "as recipes/quickstart.py."),
            ("experts", "train experts for several seeds and collect demonstrations",
             "An expert per seed (SAC, TD3 or DDPG), the best ones' demonstrations (thesis "
             "3.3.1), as recipes/ch3_experts.py."),
            ("imitate", "off-policy AIRL or DAC from demonstrations",
             "Off-policy AIRL (thesis chapter 3, Algorithm 1) or DAC (--config-name dac) from "
             "demonstrations, as recipes/ch3_off_policy_airl.py and recipes/ch3_dac.py."),
            ("transfer", "transfer a learned reward to another env",
             "Off-policy AIRL on env.id (skipped when transfer.reward is given), then SAC or "
             "SAC-MCP on transfer.env_id with the learned reward (thesis chapter 5), as "
             "recipes/ch5_transfer.py."),
            ("doubly-robust", "chapter 4: DDPG / TD3 with and without the doubly-robust critic",
             "Every variant of the config's `variants` over every seed, as "
             "recipes/ch4_doubly_robust.py.")]:
        config = RECIPES[name][0]
        s = sub.add_parser(name, help=short, description=what,
                           epilog=f"Every value of airl_torchrl/configs/{config}.yaml can be "
                                  "overridden, e.g. env.id=PointMazeLeft-v0 seeds=[0,1,2] "
                                  "trainer.total_steps=40000 run_dir=runs/mine; see --print-config. "
                                  "With -m, comma-separated values sweep (seeds=[0],[1]) through "
                                  "hydra's launcher (local processes; hydra/launcher=slurm).")
        s.add_argument("--config-name", default=config,
                       help=f"config in airl_torchrl/configs (default: {config})")
        s.add_argument("--print-config", action="store_true",
                       help="print the composed config and exit without training")
        s.add_argument("-m", "--multirun", action="store_true",
                       help="a hydra multirun: one job per combination of the swept values")
        s.add_argument("overrides", nargs="*", help="hydra overrides KEY=VALUE")
        s.set_defaults(func=_recipe)

    d = sub.add_parser("demos", help="collect a demonstration dataset from saved expert policies")
    d.add_argument("--env", required=True)
    d.add_argument("--expert", required=True, nargs="+", help="policy artifact(s) (expert.pt)")
    d.add_argument("--out", required=True)
    d.add_argument("--n-trajectories", type=int, default=50)
    d.add_argument("--subsample", type=int, default=1)
    d.add_argument("--stochastic", action="store_true", help="sample actions instead of the mean")
    d.add_argument("--seed", type=int, default=12345)
    d.add_argument("--overwrite", action="store_true")
    d.set_defaults(func=_demos)

    v = sub.add_parser("evaluate", help="evaluate a saved policy (deterministic actions unless --stochastic)")
    v.add_argument("--env", required=True)
    v.add_argument("--policy", required=True)
    v.add_argument("--episodes", type=int, default=10)
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--absorbing", action="store_true",
                   help="add the absorbing-state indicator (automatic for artifacts that record it)")
    v.add_argument("--stochastic", action="store_true",
                   help="sample actions (the policy SAC optimises) instead of taking the mean")
    v.set_defaults(func=_evaluate)

    x = sub.add_parser("export-policy", help="write a policy artifact from a trainer checkpoint")
    x.add_argument("--checkpoint", required=True, help="checkpoint.pt or checkpoint.pt.prev of a run")
    x.add_argument("--out", required=True)
    x.set_defaults(func=_export)

    a = sub.add_parser("artifacts", help="list the shipped expert policies and demonstration sets")
    a.set_defaults(func=_artifacts)

    pl = sub.add_parser("plot", help="evaluation curves (mean +- std over seeds) and a Markdown table")
    pl.add_argument("--runs", nargs="+", required=True, metavar="LABEL=GLOB",
                    help="one per method: a label and a glob of eval.csv files (one per seed); "
                         "ENV/LABEL=GLOB draws one panel per ENV")
    pl.add_argument("--out", required=True, help="PNG path; the table goes beside it as .md")
    pl.add_argument("--column", default="return", help="eval.csv column, e.g. return_learned")
    pl.add_argument("--title", default="")
    pl.add_argument("--hline", nargs="*", metavar="LABEL=VALUE",
                    help="reference lines, e.g. expert=-7.39 (ENV/expert=-7.39: in ENV's panel)")
    pl.add_argument("--reach", type=float, default=None, metavar="VALUE",
                    help="add to the table, per seed, the first env step with COLUMN >= VALUE "
                         "(e.g. 90%% of the expert's return)")
    pl.set_defaults(func=_plot)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run a subcommand; errors propagate (for programs and tests)."""
    args = build_parser().parse_args(argv)
    return args.func(args)


def input_errors() -> tuple[type[BaseException], ...]:
    """What a wrong input raises: shown as one line by :func:`console`, not as a traceback."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    return (ValueError, KeyError, OSError, RuntimeError, HydraException, OmegaConfBaseException)


def one_line(err: BaseException) -> str:
    from hydra.errors import ConfigCompositionException, OverrideParseException
    from omegaconf.errors import OmegaConfBaseException

    from airl_torchrl.configs import config_error

    if isinstance(err, OverrideParseException):
        return f"bad override {err.override!r}: {one_line(Exception(err.message))}"
    if isinstance(err, ConfigCompositionException) and err.__cause__ is not None:
        return f"{one_line(Exception(str(err)))}: {one_line(err.__cause__)}"  # what was wrong
    if isinstance(err, OmegaConfBaseException):
        return config_error(err)
    lines = [ln.strip() for ln in str(err).splitlines()
             if ln.strip() and not ln.strip().startswith("See https://hydra.cc")]
    return " ".join(lines) or type(err).__name__


def console(argv: list[str] | None = None) -> int:
    """The ``airl-torchrl`` command: :func:`main`, with input errors as one line and status 2
    (a diverged training run: one line and status 1)."""
    from airl_torchrl.guard import DivergenceError

    try:
        return main(argv)
    except KeyboardInterrupt:
        print("airl-torchrl: interrupted", file=sys.stderr)
        return 130
    except DivergenceError as err:  # a training failure, not a wrong input
        if os.environ.get("AIRL_TORCHRL_TRACEBACK"):
            raise
        print(f"airl-torchrl: training stopped: {one_line(err)}", file=sys.stderr)
        return 1
    except input_errors() as err:
        if os.environ.get("AIRL_TORCHRL_TRACEBACK") or getattr(err, "during_training", False):
            raise
        print(f"airl-torchrl: error: {one_line(err)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(console())
