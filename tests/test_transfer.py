"""Transfer with the learned reward (chapter 5): the shipped maze reward, the transfer stage,
initialisation from the imitation policy, MCP gating-only transfer, and bad input."""
import pytest
import torch
from tensordict import TensorDict

from airl_torchrl import make_env
from airl_torchrl.agents import AgentConfig, make_agent, save_policy
from airl_torchrl.artifacts import reward_path
from airl_torchrl.cli import compose
from airl_torchrl.experiment import to_dict
from airl_torchrl.imitation import load_reward_artifact
from airl_torchrl.modules.mcp import mcp_net
from airl_torchrl.transfer import build_transfer_run
from airl_torchrl.transforms import AbsorbingState

GOAL = torch.tensor([0.3, 0.5])


def maze_obs(xy):
    xy = torch.tensor(xy, dtype=torch.float32)
    return torch.cat([xy, torch.zeros(len(xy), 2)], -1)  # z = 0, absorbing indicator = 0


def test_transferred_reward_ranks_near_goal_above_far_on_the_right_maze():
    target = make_env("PointMazeRight-v0", transforms=[AbsorbingState()])
    r = load_reward_artifact(reward_path("PointMazeLeft-v0"), target)
    near, far = maze_obs([[0.3, 0.48], [0.28, 0.5]]), maze_obs([[0.3, 0.0], [0.55, -0.05]])
    with torch.no_grad():
        r_near = r(TensorDict({"observation": near, "action": torch.zeros(2, 2)}, [2]))
        r_far = r(TensorDict({"observation": far, "action": torch.zeros(2, 2)}, [2]))
    assert r_near.min() > r_far.max()
    # over a grid of the maze, r_psi tracks the true reward -||s - goal||
    xs = torch.linspace(-0.05, 0.55, 9)
    grid = torch.stack(torch.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2)
    with torch.no_grad():
        rv = r(TensorDict({"observation": maze_obs(grid.tolist()), "action": torch.zeros(81, 2)}, [81]))
    corr = torch.corrcoef(torch.stack([rv.flatten(), -(grid - GOAL).norm(dim=-1)]))[0, 1]
    assert corr > 0.8, corr


def transfer_cfg(run_dir, *overrides):
    return to_dict(compose("transfer", [
        "transfer.trainer.total_steps=300", "transfer.trainer.warmup_steps=200",
        "trainer.eval_every=300", "trainer.eval_episodes=1", "trainer.progress=false",
        "logger.wandb=false", "agent.hidden=[32,32]", f"run_dir={run_dir}", *overrides]))


def test_transfer_stage_trains_on_the_learned_reward_and_reports_the_true_return(tmp_path):
    trainer = build_transfer_run(transfer_cfg(tmp_path), 0, tmp_path / "t", reward_path("PointMazeLeft-v0"))
    data = trainer.env.rollout(5)
    r = load_reward_artifact(reward_path("PointMazeLeft-v0"))
    with torch.no_grad():  # the training env's reward is r_psi(s) ...
        torch.testing.assert_close(data["next", "reward"], r(data))
    goal = torch.tensor([0.3, 0.5, 0.0])  # ... and the env's own reward is kept beside it
    expected = -(data["observation"][:, :3] - goal).norm(dim=-1, keepdim=True) - 1e-3 * data["action"].pow(2).sum(-1, keepdim=True)
    torch.testing.assert_close(data["next", "env_reward"], expected, rtol=1e-5, atol=1e-5)
    final = trainer.train()
    ev = trainer.eval_env.rollout(100, trainer.agent.policy_eval)
    assert "env_reward" not in ev["next"].keys()  # evaluation uses the true reward
    assert final["return"] < 0 and "return_learned" in final
    assert trainer.env.observation_spec["observation"].shape[-1] == 4


def test_transfer_from_the_imitation_policy(tmp_path):
    env = make_env("PointMazeRight-v0", transforms=[AbsorbingState()])
    imitation = make_agent(env, AgentConfig(hidden=(32, 32)))
    save_policy(tmp_path / "policy.pt", imitation, "PointMazeLeft-v0", env)
    trainer = build_transfer_run(transfer_cfg(tmp_path, "transfer.init=imitation"), 0, tmp_path / "t",
                                 reward_path("PointMazeLeft-v0"), tmp_path / "policy.pt")
    for a, b in zip(trainer.agent.policy_eval.parameters(), imitation.policy_eval.parameters()):
        torch.testing.assert_close(a, b)
    with pytest.raises(ValueError, match="imitation policy"):
        build_transfer_run(transfer_cfg(tmp_path, "transfer.init=imitation"), 0, tmp_path / "u",
                           reward_path("PointMazeLeft-v0"), None)
    # an MCP imitation policy cannot seed a Gaussian actor (nor 4 primitives 8): one line says so
    mcp = make_agent(env, AgentConfig(hidden=(32, 32), actor="mcp", mcp_primitives=4))
    save_policy(tmp_path / "mcp.pt", mcp, "PointMazeLeft-v0", env)
    for overrides in ([], ["agent.actor=mcp", "agent.mcp_primitives=8"]):
        with pytest.raises(ValueError, match="is an actor with \\{'actor': 'mcp', 'mcp_primitives': 4"):
            build_transfer_run(transfer_cfg(tmp_path, "transfer.init=imitation", *overrides), 0,
                               tmp_path / "v", reward_path("PointMazeLeft-v0"), tmp_path / "mcp.pt")


def test_mcp_gating_only_transfer_keeps_the_primitives(tmp_path):
    cfg = transfer_cfg(tmp_path, "agent.actor=mcp", "agent.mcp_primitives=4",
                       "transfer.mcp_train=gating", "transfer.reset_gating=true")
    trainer = build_transfer_run(cfg, 0, tmp_path / "t", reward_path("PointMazeLeft-v0"))
    net = mcp_net(trainer.agent.policy_eval)
    prims = [p.detach().clone() for p in net.primitives.parameters()]
    gate = [p.detach().clone() for p in net.gating.parameters()]
    trainer.train()
    assert all(torch.equal(a, b) for a, b in zip(prims, net.primitives.parameters()))
    assert any(not torch.equal(a, b) for a, b in zip(gate, net.gating.parameters()))


def test_reward_artifact_of_another_observation_shape_is_rejected(tmp_path):
    cfg = transfer_cfg(tmp_path, "transfer.env_id=Hopper-v5")
    with pytest.raises(ValueError, match="observation dim 4.*has 12"):
        build_transfer_run(cfg, 0, tmp_path / "t", reward_path("PointMazeLeft-v0"))
    with pytest.raises(ValueError, match="transfer.init"):
        build_transfer_run(transfer_cfg(tmp_path, "transfer.init=finetune"), 0, tmp_path / "u",
                           reward_path("PointMazeLeft-v0"))


def test_transfer_inputs_normalised_by_the_source_demonstrations(tmp_path):
    """transfer.agent.obs_norm=expert (the quickstart's): the transfer SAC's inputs are
    normalised by the states of the demonstrations r_psi was learned from (the target env has
    none), the absorbing indicator passed unchanged; the imitation stage's agent is untouched."""
    from airl_torchrl.configs import TransferRunConfig, parse_config
    from airl_torchrl.imitation import expert_state_stats, load_expert_data
    from airl_torchrl.modules import find_obs_norm

    cfg = transfer_cfg(tmp_path, "+transfer.agent.obs_norm=expert")
    trainer = build_transfer_run(cfg, 0, tmp_path / "t", reward_path("PointMazeLeft-v0"))
    norm = find_obs_norm(trainer.agent.policy_eval)
    parsed = parse_config(TransferRunConfig, cfg)
    left = load_expert_data(parsed.demos, "PointMazeLeft-v0", True)
    loc, scale = expert_state_stats(left, True)
    torch.testing.assert_close(norm.loc, loc)
    torch.testing.assert_close(norm.scale, scale)
    assert norm.absorbing and loc[-1] == 0 and scale[-1] == 1
    obs = left.data["observation"].float()
    torch.testing.assert_close(loc[:2], obs[obs[:, -1] == 0][:, :2].mean(0))
    right = load_expert_data(parsed.demos, "PointMazeRight-v0", True)  # not the target's states
    assert not torch.allclose(expert_state_stats(right, True)[0], loc, atol=1e-3)
    assert parsed.agent.obs_norm is None and parsed.stage().agent.obs_norm == "expert"
    trainer.close()


def test_transfer_config_traps_are_errors(tmp_path):
    from airl_torchrl.configs import TransferRunConfig, parse_config

    with pytest.raises(ValueError, match="transfer.random_starts: Key 'random_starts' not in 'TransferSection'"):
        parse_config(TransferRunConfig, transfer_cfg(tmp_path, "+transfer.random_starts=true"))
    with pytest.raises(ValueError, match="need an MCP actor"):
        parse_config(TransferRunConfig, transfer_cfg(tmp_path, "transfer.mcp_train=gating"))


def test_top_level_trainer_settings_reach_the_transfer_stage(tmp_path):
    cfg = to_dict(compose("transfer", ["trainer.total_steps=250", "trainer.batch_size=16",
                                       "trainer.progress=false", "logger.wandb=false",
                                       "agent.hidden=[16,16]", f"run_dir={tmp_path}"]))
    trainer = build_transfer_run(cfg, 0, tmp_path / "t", reward_path("PointMazeLeft-v0"))
    assert trainer.cfg.total_steps == 250 and trainer.cfg.batch_size == 16
    assert trainer.cfg.schedule == "step"


def test_random_start_draws_come_from_the_seed_not_from_what_ran_before(tmp_path):
    """The start phase's lengths are drawn from a generator of the run's seed, not from the
    global stream, which whatever else runs in the process moves on."""
    def start_steps(name, seed, draw_before):
        trainer = build_transfer_run(transfer_cfg(tmp_path, "transfer.random_start=true"), seed,
                                     tmp_path / name, reward_path("PointMazeLeft-v0"))
        torch.manual_seed(draw_before)  # the global stream, as something else left it
        try:
            starts = next(t for t in trainer.env.transform if type(t).__name__ == "RandomStartStates")
            steps = []
            for _ in range(5):
                trainer.env.reset()
                steps.append(starts.last_start_steps)
            return steps
        finally:
            trainer.close()

    first = start_steps("a", 0, draw_before=1)
    assert start_steps("b", 0, draw_before=2) == first
    assert start_steps("c", 1, draw_before=1) != first


def test_the_imitation_policy_row_leaves_the_transfer_run_as_it_was(tmp_path):
    """Evaluating the imitation policy on the target env (the report's "not retrained" row)
    builds an actor, which draws from torch's global stream: the transfer must train the same
    weights with and without that row."""
    from airl_torchrl.agents import load_policy
    from airl_torchrl.transfer import run_transfer

    env = make_env("PointMazeRight-v0", transforms=[AbsorbingState()])
    save_policy(tmp_path / "policy.pt", make_agent(env, AgentConfig(hidden=(32, 32))), "PointMazeLeft-v0", env)

    def transferred(name, *policy):
        summary = run_transfer(transfer_cfg(tmp_path / name, f"transfer.reward={reward_path('PointMazeLeft-v0')}",
                                            *policy))
        actor = load_policy(tmp_path / name / "seed_0" / "transfer" / "policy.pt", env)
        return summary["seeds"][0], list(actor.parameters())

    alone, weights_alone = transferred("alone")
    with_row, weights = transferred("with_row", f"transfer.policy={tmp_path / 'policy.pt'}")
    assert "imitation_return_target" in with_row and "imitation_return_target" not in alone
    for a, b in zip(weights, weights_alone):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert with_row["transfer_return"] == alone["transfer_return"]
