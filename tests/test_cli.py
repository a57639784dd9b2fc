"""The airl-torchrl command: help of every subcommand, one-line errors for bad input, and the
imitate / transfer subcommands at a tiny budget."""
import json
import os
import subprocess
import sys

import pytest
import torch

from airl_torchrl.artifacts import demos_path, reward_path
from airl_torchrl.cli import build_parser, console, main

TINY = ["trainer.total_steps=200", "trainer.warmup_steps=100", "trainer.eval_every=100",
        "trainer.eval_episodes=1", "trainer.batch_size=32", "trainer.progress=false",
        "discriminator.batch_size=32", "discriminator.hidden=[16]", "agent.hidden=[16,16]",
        "demos.n_trajectories=2", "logger.wandb=false", "threads=1"]


def last_json(out: str) -> dict:
    """The JSON summary a subcommand prints last (after the training log lines)."""
    start = out.rfind("\n{\n")
    return json.loads(out[start + 1:] if start >= 0 else out)


def subcommands() -> list[str]:
    parser = build_parser()
    return sorted(next(a for a in parser._subparsers._group_actions).choices)


def test_imitate_and_transfer_are_subcommands():
    assert {"quickstart", "imitate", "transfer", "experts", "plot"} <= set(subcommands())


@pytest.mark.parametrize("command", subcommands())
def test_every_subcommand_has_help(command, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([command, "--help"])
    assert exit_.value.code == 0
    assert f"usage: airl-torchrl {command}" in capsys.readouterr().out


@pytest.mark.parametrize("argv, says", [
    (["imitate", "trainer.nosuch=1"], "Could not override 'trainer.nosuch'"),
    (["imitate", "seeds=[0"], "bad override 'seeds=[0'"),
    (["imitate", "--config-name", "nosuch"], "choose from dac, "),
    (["imitate", "--config-name", "experts"], "has no 'discriminator' section"),
    (["imitate", "env.id=NoSuchEnv-v9"], "unknown env id 'NoSuchEnv-v9'"),
    (["imitate", "discriminator.method=gail"], "discriminator.method must be one of"),
    (["imitate", "discriminator.hidden=100"], "discriminator.hidden: Invalid value assigned: int is not a ListConfig"),
    (["imitate", "agent.hidden=256"], "agent.hidden: Invalid value assigned"),
    (["imitate", "agent.hidden=[256,0]"], "agent.hidden must be a list of hidden-layer widths"),
    (["imitate", "seeds=[]"], "seeds must list at least one seed"),
    (["imitate", "seeds=[a]"], "seeds[0]: Value 'a' of type 'str' could not be converted to Integer"),
    (["imitate", "threads=0"], "threads must be a positive integer"),
    (["imitate", "env.device=nosuch"], "env.device must be a torch device"),
    (["transfer", "seeds=[]"], "seeds must list at least one seed"),
    (["transfer", "+transfer.trainer.buffer_size=100"], "buffer_size (100) must be at least"),
    (["transfer", "+transfer.agent.tau=2"], "tau must be in (0, 1]"),
    (["transfer", "transfer.reward=/no/such/reward.pt"], "transfer.reward: no such file /no/such/reward.pt"),
    (["transfer", "transfer.policy=/no/such/policy.pt"], "transfer.policy: no such file"),
    (["transfer", "+transfer.nosuch=1"], "unknown transfer options ['nosuch']"),
    (["transfer", "transfer.env_id=NoSuchEnv-v9"], "unknown env id 'NoSuchEnv-v9'"),
    # a value of the wrong type names its key and the schema's type (not a TypeError deep in
    # a check); a switch takes true/false (or yes/no, on/off), nothing else
    (["imitate", "agent.lr=abc"], "agent.lr: Value 'abc' of type 'str' could not be converted to Float"),
    (["imitate", "discriminator.gp_weight=abc"], "discriminator.gp_weight: Value 'abc'"),
    (["imitate", "discriminator.gp_weight=-1"], "discriminator.gp_weight must be >= 0"),
    (["imitate", "discriminator.gp_center=2"], "gp_center must be 1"),
    (["imitate", "--config-name", "dac", "discriminator.behaviour_log_prob=true"],
     "behaviour_log_prob is implemented for AIRL only"),
    (["imitate", "trainer.warmup_steps=1.5"], "trainer.warmup_steps: Value '1.5' of type 'float' could not be converted to Integer"),
    (["imitate", "absorbing=maybe"], "absorbing: Value 'maybe' is not a valid bool"),
    (["imitate", "logger.wandb=maybe"], "logger.wandb: Value 'maybe' is not a valid bool"),
    (["imitate", "absorbing=null"], "absorbing: field 'absorbing' is not Optional"),
    (["imitate", "env.num_envs=0"], "env.num_envs must be a positive integer, got 0"),
    (["imitate", "env.batched=threads"], "env.batched must be one of ('serial', 'parallel')"),
    (["transfer", "transfer.init=imitation", "+transfer.agent.actor=mcp"],
     "the imitation stage's policy (agent) is an actor with {'actor': 'gaussian'"),
    (["imitate", "discriminator.reward_input=foo"], "discriminator.reward_input must be one of"),
    (["imitate", "agent.activation=bogus"], "agent.activation must be one of ('relu', 'tanh'"),
    (["imitate", "agent.mcp_composition=bogus"], "agent.mcp_composition must be one of ('precision'"),
    (["imitate", "agent.loss_function=bogus"], "agent.loss_function must be one of ('l2', 'l1'"),
    (["imitate", "discriminator.activation=bogus"], "discriminator.activation must be one of"),
    (["imitate", "+env.foo=1"], "unknown env options ['foo']"),
    (["imitate", "+logger.foo=1"], "unknown logger options ['foo']"),
    (["imitate", "+demos.foo=1"], "unknown demos options ['foo']"),
    (["transfer", "transfer.random_start=maybe"], "transfer.random_start: Value 'maybe' is not a valid bool"),
    (["transfer", "+transfer.agent.lr=abc"], "transfer.agent.lr: Value 'abc' of type 'str' could not be converted to Float"),
    (["transfer", "discriminator.gp_weight=abc"], "discriminator.gp_weight: Value 'abc'"),
    (["transfer", "transfer.init=imitation", f"transfer.reward={reward_path('PointMazeLeft-v0')}"],
     "needs the imitation policy too"),
    # demonstrations of another env: their shapes, or (same shapes) their env id
    (["imitate", "env.id=Hopper-v5", f"demos.path={demos_path('PointMazeLeft-v0')}"],
     "demonstration observation shape (3,) does not match the env's (11,)"),
    (["imitate", "env.id=PointMazeRight-v0", f"demos.path={demos_path('PointMazeLeft-v0')}"],
     "are of 'PointMazeLeft-v0', the learner's env is 'PointMazeRight-v0'"),
    (["transfer", "env.id=PointMazeRight-v0", f"demos.path={demos_path('PointMazeLeft-v0')}"],
     "are of 'PointMazeLeft-v0'"),
    (["imitate", "env.num_envs=2", "trainer.frames_per_batch=3"],
     "trainer.frames_per_batch (3) must be a multiple of env.num_envs (2)"),
])
def test_bad_input_is_one_line_and_a_nonzero_exit(argv, says, tmp_path, capsys):
    run = tmp_path / "run"
    assert console([*argv, f"run_dir={run}", *TINY[:1]]) == 2
    err = capsys.readouterr().err
    assert err.startswith("airl-torchrl: error: ") and says in err, err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not run.exists()  # refused before a run folder was made


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the error of a machine without a GPU")
def test_cuda_without_a_gpu_is_one_clear_error(tmp_path, capsys):
    run = tmp_path / "run"
    assert console(["imitate", "env.device=cuda", f"run_dir={run}", *TINY[:1]]) == 2
    err = capsys.readouterr().err
    assert "env.device=cuda, but torch.cuda.is_available() is False" in err and "Traceback" not in err
    assert not run.exists()


def test_the_console_script_prints_no_traceback():
    out = subprocess.run([sys.executable, "-m", "airl_torchrl.cli", "imitate", "trainer.nosuch=1"],
                         capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONWARNINGS": "ignore"})
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert out.stderr.strip().splitlines()[-1].startswith("airl-torchrl: error: Could not override")


def test_print_config_shows_the_composed_config_without_training(capsys):
    assert console(["imitate", "--config-name", "dac", "--print-config", "seeds=[3]"]) == 0
    out = capsys.readouterr().out
    assert "method: dac" in out and "algorithm: td3" in out and "- 3" in out


@pytest.mark.parametrize("config_name", ["off_policy_airl", "dac"])
def test_imitate_trains_a_few_hundred_steps(config_name, tmp_path, capsys):
    run = tmp_path / "run"
    assert console(["imitate", "--config-name", config_name, f"run_dir={run}", *TINY]) == 0
    printed = last_json(capsys.readouterr().out)
    assert printed["run_dir"] == str(run) and printed["seeds"][0]["env_steps"] == 200
    assert (run / "seed_0" / "eval.csv").is_file() and (run / "seed_0" / "policy.pt").is_file()
    assert (run / "seed_0" / "reward.pt").is_file() == (config_name == "off_policy_airl")


def test_transfer_runs_from_the_shipped_reward(tmp_path, capsys):
    run = tmp_path / "run"
    assert console(["transfer", f"transfer.reward={reward_path('PointMazeLeft-v0')}",
                    f"run_dir={run}", *TINY]) == 0
    printed = last_json(capsys.readouterr().out)
    assert printed["target"] == "PointMazeRight-v0" and printed["seeds"][0]["env_steps"] == 200
    assert (run / "seed_0" / "transfer" / "eval.csv").is_file()
    assert not (run / "seed_0" / "imitation").exists()  # the reward was given
    # the transferred policy is an artifact that reads the absorbing indicator, and a transfer
    # checkpoint exports the same policy (also one saved without the "absorbing" entry)
    from airl_torchrl.cli import _checkpoint_absorbing
    from airl_torchrl.io import load_checkpoint

    policy = load_checkpoint(run / "seed_0" / "transfer" / "policy.pt")
    assert policy["absorbing"] is True and policy["env_id"] == "PointMazeRight-v0"
    ckpt = run / "seed_0" / "transfer" / "checkpoint.pt"
    assert console(["export-policy", "--checkpoint", str(ckpt), "--out", str(tmp_path / "p.pt")]) == 0
    exported = load_checkpoint(tmp_path / "p.pt")
    assert exported["absorbing"] is True
    for k, v in policy["actor"].items():  # the last weights, as the run saved them
        assert torch.equal(v, exported["actor"][k]), k
    old = {k: v for k, v in load_checkpoint(ckpt).items() if k != "absorbing"}
    assert _checkpoint_absorbing(old) is True  # read from its reward artifact
    capsys.readouterr()
    assert console(["evaluate", "--env", "PointMazeRight-v0", "--episodes", "1",
                    "--policy", str(run / "seed_0" / "transfer" / "policy.pt")]) == 0
    assert last_json(capsys.readouterr().out)["length"] == 100


def test_a_diverged_run_is_a_training_failure_not_an_input_error(monkeypatch, capsys):
    import airl_torchrl.cli as cli
    from airl_torchrl.guard import DivergenceError

    def diverge(argv):
        raise DivergenceError("loss_qvalue", "SACLoss", 17)

    monkeypatch.setattr(cli, "main", diverge)
    assert console(["imitate"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("airl-torchrl: training stopped: ") and "loss_qvalue" in err, err


def test_evaluate_names_a_missing_policy_file(capsys):
    assert console(["evaluate", "--env", "PointMazeLeft-v0", "--policy", "/no/such/policy.pt"]) == 2
    err = capsys.readouterr().err
    assert "--policy: no such file /no/such/policy.pt" in err and "Traceback" not in err


def test_evaluate_samples_actions_with_stochastic_reproducibly(capsys):
    from airl_torchrl.artifacts import expert_path

    argv = ["evaluate", "--env", "PointMazeLeft-v0", "--episodes", "3",
            "--policy", str(expert_path("PointMazeLeft-v0"))]
    runs = []
    for extra in ([], ["--stochastic"], ["--stochastic"]):
        assert console(argv + extra) == 0
        runs.append(last_json(capsys.readouterr().out))
    mean, sampled, again = runs
    assert mean["return"] > -7.5 and mean["return_std"] < 0.05  # the shipped expert: -7.39
    # sampled actions jitter around the goal instead of resting at the mean's fixed point
    assert sampled["return"] < mean["return"] - 0.5
    assert sampled == again  # --seed fixes the sampled actions too
