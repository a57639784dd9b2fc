"""Off-policy AIRL / DAC composed: discriminator learning on real data, a tiny end-to-end run,
the reward artifact, and the errors for mismatched inputs."""
import json

import pytest
import torch
from tensordict import TensorDict

from airl_torchrl.configs import Demos
from airl_torchrl import make_env
from airl_torchrl.agents import AgentConfig, make_agent
from airl_torchrl.artifacts import demos_path
from airl_torchrl.data import DemonstrationError, load_demonstrations
from airl_torchrl.experiment import to_dict
from airl_torchrl.imitation import build_imitation_run, load_reward_artifact, save_reward_artifact
from airl_torchrl.modules import AIRLDiscriminator
from airl_torchrl.objectives import AIRLLoss
from airl_torchrl.transforms import AbsorbingState, wrap_absorbing_demonstrations
from airl_torchrl.cli import compose

GOAL = torch.tensor([0.3, 0.5, 0.0])


def test_discriminator_separates_expert_from_random_and_reward_tracks_true_reward():
    torch.manual_seed(0)
    env = make_env("PointMazeLeft-v0", seed=0)
    expert = load_demonstrations(demos_path("PointMazeLeft-v0"), env=env).data.to_tensordict()
    random_data = torch.cat([env.rollout(100) for _ in range(5)], 0)  # random actions
    actor = make_agent(env, AgentConfig(hidden=(32, 32))).policy_eval
    disc = AIRLDiscriminator(3, 2, gamma=0.99, reward_input="state")
    loss = AIRLLoss(disc, actor)
    opt = torch.optim.Adam(disc.parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(0)

    def batch(n=128):
        ie = torch.randint(expert.shape[0], (n,), generator=g)
        ip = torch.randint(random_data.shape[0], (n,), generator=g)
        return TensorDict({"expert": expert[ie], "policy": random_data[ip]}, [])

    for _ in range(300):
        out = loss(batch())
        opt.zero_grad()
        (out["loss_discriminator"] + out["loss_gradient_penalty"]).backward()
        opt.step()
    with torch.no_grad():
        held_out = loss(batch(512))
    assert held_out["accuracy_expert"] > 0.9 and held_out["accuracy_policy"] > 0.9
    states = torch.cat([expert["observation"], random_data["observation"]])
    with torch.no_grad():
        r_psi = disc.g(states).squeeze(-1)
    true_r = -(states - GOAL).norm(dim=-1)
    corr = torch.corrcoef(torch.stack([r_psi, true_r]))[0, 1]
    assert corr > 0.3, corr


def tiny_cfg(run_dir, **over):
    cfg = to_dict(compose("off_policy_airl", [
        "trainer.total_steps=400", "trainer.warmup_steps=200", "trainer.eval_every=200",
        "trainer.eval_episodes=1", "trainer.batch_size=64", "trainer.progress=false",
        "discriminator.batch_size=64", "agent.hidden=[32,32]", "logger.wandb=false",
        "demos.n_trajectories=3", f"run_dir={run_dir}"]))
    for k, v in over.items():
        section, key = k.split("__")
        cfg[section][key] = v
    return cfg


def test_tiny_airl_run_logs_learned_return_and_saves_a_transferable_reward(tmp_path):
    trainer = build_imitation_run(tiny_cfg(tmp_path), 0, tmp_path / "seed_0")
    final = trainer.train()
    # episodes end at steps 100..400; updates from the one ending at the 200-step warm-up on
    assert "return_learned" in final and trainer.agent.num_updates == 300
    assert trainer._last_losses["discriminator"]["loss_discriminator"] > 0
    save_reward_artifact(tmp_path / "reward.pt", trainer)
    target = make_env("PointMazeRight-v0", transforms=[AbsorbingState()])
    r = load_reward_artifact(tmp_path / "reward.pt", target)
    assert r.metadata["absorbing"] and r.metadata["gamma"] == 0.99
    td = target.rollout(5)
    assert r(td).shape == (5, 1)
    # a target env without the absorbing indicator does not fit the artifact
    with pytest.raises(ValueError, match="observation dim 4.*has 3.*AbsorbingState"):
        load_reward_artifact(tmp_path / "reward.pt", make_env("PointMazeRight-v0"))
    with pytest.raises(ValueError, match="observation dim 4.*has 12"):
        load_reward_artifact(tmp_path / "reward.pt", make_env("Hopper-v5", transforms=[AbsorbingState()]))


def test_tiny_dac_run(tmp_path):
    cfg = to_dict(compose("dac", [
        "trainer.total_steps=300", "trainer.warmup_steps=200", "trainer.eval_every=300",
        "trainer.eval_episodes=1", "trainer.batch_size=32", "trainer.progress=false",
        "discriminator.batch_size=32", "agent.hidden=[32,32]", "logger.wandb=false",
        "demos.n_trajectories=2", f"run_dir={tmp_path}"]))
    trainer = build_imitation_run(cfg, 0, tmp_path / "seed_0")
    trainer.train()
    assert trainer.agent.num_updates == 101  # step schedule: one update per step after warm-up
    with pytest.raises(ValueError, match="DAC"):
        save_reward_artifact(tmp_path / "r.pt", trainer)


def test_mismatched_demonstrations_are_rejected(tmp_path):
    # demonstrations of another env (other shape)
    cfg = tiny_cfg(tmp_path, env__id="Hopper-v5", demos__path=str(demos_path("PointMazeLeft-v0")))
    with pytest.raises(DemonstrationError, match=r"observation shape \(3,\).*\(11,\)"):
        build_imitation_run(cfg, 0, tmp_path / "a")
    # same shape, other env id
    cfg = tiny_cfg(tmp_path, env__id="PointMazeRight-v0", demos__path=str(demos_path("PointMazeLeft-v0")))
    with pytest.raises(ValueError, match="are of 'PointMazeLeft-v0'"):
        build_imitation_run(cfg, 0, tmp_path / "b")
    with pytest.raises(ValueError, match="n_trajectories"):
        build_imitation_run(tiny_cfg(tmp_path, demos__n_trajectories=10_000), 0, tmp_path / "c")


def test_absorbing_mismatch_is_named():
    env_abs = make_env("PointMazeLeft-v0", transforms=[AbsorbingState()])
    env_plain = make_env("PointMazeLeft-v0")
    demos = load_demonstrations(demos_path("PointMazeLeft-v0"))
    with pytest.raises(DemonstrationError, match="learner uses absorbing states but the demonstrations are not wrapped"):
        demos.check_env(env_abs)
    wrapped = type(demos)(wrap_absorbing_demonstrations(demos.data.to_tensordict()), {**demos.metadata, "absorbing": True})
    wrapped.check_env(env_abs)
    with pytest.raises(DemonstrationError, match="wrapped with absorbing states but the learner"):
        wrapped.check_env(env_plain)


def test_bad_imitation_config(tmp_path):
    with pytest.raises(ValueError, match="SAC generator"):
        build_imitation_run(tiny_cfg(tmp_path, agent__algorithm="td3"), 0, tmp_path / "a")
    with pytest.raises(ValueError, match="discriminator.method"):
        build_imitation_run(tiny_cfg(tmp_path, discriminator__method="gail"), 0, tmp_path / "b")
    with pytest.raises(ValueError, match="implementation"):
        build_imitation_run(tiny_cfg(tmp_path, discriminator__implementation=7), 0, tmp_path / "c")
    with pytest.raises(ValueError, match="policy_window"):
        build_imitation_run(tiny_cfg(tmp_path, discriminator__policy_window=10), 0, tmp_path / "d")
    with pytest.raises(ValueError, match="max_updates"):
        build_imitation_run(tiny_cfg(tmp_path, discriminator__max_updates=-1), 0, tmp_path / "e")


def test_discriminator_frozen_after_max_updates_also_when_resumed(tmp_path):
    # 400 steps, 200 of warm-up, 100-step episodes: Algorithm 1 gives 300 updates of each phase
    # (the episodes ending at steps 200, 300, 400)
    trainer = build_imitation_run(tiny_cfg(tmp_path, discriminator__max_updates=50), 0, tmp_path)
    trainer.train()
    du = trainer.phases[0][1]
    assert du.steps_taken == 50 and trainer.agent.num_updates == 300
    assert "discriminator" not in trainer._last_losses  # nothing stale logged once frozen
    frozen = {k: v.clone() for k, v in du.loss.discriminator.state_dict().items()}
    resumed = build_imitation_run(tiny_cfg(tmp_path, discriminator__max_updates=50,
                                           trainer__total_steps=600), 0, tmp_path)
    resumed.fit(resume=True)
    du2 = resumed.phases[0][1]
    assert du2.steps_taken == 50 and resumed.agent.num_updates == 500
    for k, v in du2.loss.discriminator.state_dict().items():
        assert torch.equal(v, frozen[k]), k
    # without the limit the same run trains D on every update
    free = build_imitation_run(tiny_cfg(tmp_path / "free"), 0, tmp_path / "free")
    free.train()
    assert free.phases[0][1].steps_taken == free.agent.num_updates == 300


def test_policy_window_draws_only_the_newest_transitions_of_the_ring_buffer():
    from airl_torchrl.imitation import DiscriminatorUpdate
    from airl_torchrl.trainer import make_replay_buffer

    rb = make_replay_buffer(10, 4)
    for i in range(13):  # a ring of 10: storage holds 10, 11, 12, 3, 4, ..., 9
        rb.extend(TensorDict({"x": torch.tensor([[float(i)]])}, [1]))
    whole = DiscriminatorUpdate(None, None, None, rb, batch_size=400)
    recent = DiscriminatorUpdate(None, None, None, rb, batch_size=400, policy_window=4)
    torch.manual_seed(0)
    drawn = rb.storage[recent.policy_indices()]["x"].flatten()
    assert set(drawn.tolist()) == {9.0, 10.0, 11.0, 12.0}  # the 4 newest, across the wrap
    assert set(rb.storage[whole.policy_indices()]["x"].flatten().tolist()) == set(map(float, range(3, 13)))
    big = DiscriminatorUpdate(None, None, None, rb, batch_size=400, policy_window=50)
    assert len(set(rb.storage[big.policy_indices()]["x"].flatten().tolist())) == 10  # window > buffer


def test_expert_buffer_keeps_what_the_discriminator_reads(tmp_path):
    """build_imitation_run's expert buffer is a TorchRL buffer of the entries D reads (and the
    absorbing states' weights); D's expert batch is its ``sample``."""
    from torchrl.data import TensorDictReplayBuffer

    trainer = build_imitation_run(tiny_cfg(tmp_path), 0, tmp_path)
    du = trainer.phases[0][1]
    eb = du.expert_buffer
    assert type(eb) is TensorDictReplayBuffer
    assert set(eb[:].keys(True, True)) == {
        "observation", "action", ("next", "observation"), ("next", "terminated"), "weight", "index"}
    env = trainer.env
    du.policy_buffer.extend(torch.stack([env.rand_step(env.reset()) for _ in range(80)]))
    torch.manual_seed(3)
    torch.randint(80, (du.batch_size,))  # D draws its policy half first
    sampled = eb.sample(du.batch_size)
    torch.manual_seed(3)
    batch = du.batch()["expert"]
    assert batch.batch_size == (64,)
    for key in sampled.keys(True, True):
        assert torch.equal(batch[key], sampled[key]), key


def test_compiled_discriminator_relabels_the_generators_batches_as_the_eager_reward(tmp_path):
    """discriminator.compile compiles the buffer's relabeling too: the sampled batch's reward
    is r_psi of its states, as the eager reward computes it, and one graph serves every batch
    and every D update."""
    from torch._dynamo import config as dynamo_config

    trainer = build_imitation_run(tiny_cfg(tmp_path, discriminator__compile=True), 0, tmp_path)
    rb, loss, du = trainer.replay_buffer, trainer.reward_loss, trainer.phases[0][1]
    assert hasattr(rb.transform[0].reward_fn, "_torchdynamo_orig_callable")  # compiled
    env = trainer.env
    rb.extend(torch.stack([env.rand_step(env.reset()) for _ in range(80)]))
    batch = rb.sample()  # compiles (the code object's cache is shared with other tests' runs)
    torch.testing.assert_close(batch["next", "reward"], loss.reward(batch), rtol=1e-5, atol=1e-6)
    du()  # compiles D's update for this run
    with dynamo_config.patch(error_on_recompile=True):
        du()  # D changes again: the relabeling graph reads its new weights
        batch = rb.sample()
    torch.testing.assert_close(batch["next", "reward"], loss.reward(batch), rtol=1e-5, atol=1e-6)


def test_airl_run_with_a_policy_window_trains_on_the_newest_transitions(tmp_path):
    trainer = build_imitation_run(tiny_cfg(tmp_path, discriminator__policy_window=100), 0, tmp_path)
    du = trainer.phases[0][1]
    drawn = []
    def recording():
        idx = type(du).policy_indices(du)
        drawn.append((idx, len(du.policy_buffer)))
        return idx
    du.policy_indices = recording
    trainer.train()
    assert du.updates == len(drawn) > 0
    for idx, n in drawn:  # no ring wrap at this size: the newest 100 are n - 100 .. n - 1
        assert (idx >= n - 100).all() and (idx < n).all()
    assert trainer.reward_loss.policy_log_prob is not None  # sac_loss=fast: closed-form log pi
    plain = build_imitation_run(tiny_cfg(tmp_path, agent__sac_loss="torchrl"), 0, tmp_path / "p")
    assert plain.reward_loss.policy_log_prob is None  # SACLoss: the actor's TanhNormal


def test_cli_evaluates_an_imitation_policy_with_the_absorbing_indicator(tmp_path, capsys):
    from airl_torchrl.agents import save_policy
    from airl_torchrl.cli import console as main  # errors: one line, status 2

    trainer = build_imitation_run(tiny_cfg(tmp_path, trainer__total_steps=200), 0, tmp_path / "run")
    trainer.train()
    flagged, bare = tmp_path / "flagged.pt", tmp_path / "bare.pt"
    save_policy(flagged, trainer.agent, "PointMazeLeft-v0", trainer.env, absorbing=True)
    save_policy(bare, trainer.agent, "PointMazeLeft-v0", trainer.env)  # an artifact of before
    evaluate = ["evaluate", "--env", "PointMazeRight-v0", "--episodes", "1", "--policy"]
    assert main([*evaluate, str(flagged)]) == 0  # on the *other* maze: the transfer baseline
    assert json.loads(capsys.readouterr().out)["length"] == 100
    assert main([*evaluate, str(bare)]) == 2
    assert "absorbing-state indicator" in capsys.readouterr().err
    assert main([*evaluate, str(bare), "--absorbing"]) == 0


def test_normalised_airl_run_uses_the_expert_state_stats_and_its_artifact_keeps_them(tmp_path):
    from airl_torchrl.imitation import expert_state_stats, load_expert_data

    trainer = build_imitation_run(tiny_cfg(tmp_path, discriminator__normalize_obs=True), 0,
                                  tmp_path / "seed_0")
    disc = trainer.reward_loss.discriminator
    expert = load_expert_data(Demos(n_trajectories=3), "PointMazeLeft-v0", absorbing=True)
    real = expert.data["observation"]  # the maze only truncates: no absorbing rows here
    assert torch.allclose(disc.obs_loc[:2], real[:, :2].mean(0))
    assert torch.allclose(disc.obs_scale[:2], real[:, :2].std(0))
    assert disc.obs_loc[-1] == 0 and disc.obs_scale[-1] == 1  # the indicator passes unchanged
    assert torch.equal(expert_state_stats(expert, True)[1], disc.obs_scale)
    trainer.train()
    save_reward_artifact(tmp_path / "reward.pt", trainer)
    target = make_env("PointMazeRight-v0", transforms=[AbsorbingState()])
    r = load_reward_artifact(tmp_path / "reward.pt", target)
    td = target.rollout(5)
    assert torch.allclose(r(td), disc.g(td["observation"]))
    assert torch.equal(r.disc.obs_scale, disc.obs_scale)
    with pytest.raises(ValueError, match="AIRL only"):
        build_imitation_run(tiny_cfg(tmp_path, discriminator__normalize_obs=True,
                                     discriminator__method="dac"), 0, tmp_path / "dac")


def test_expert_state_stats_leave_out_absorbing_states():
    from airl_torchrl.data import Demonstrations
    from airl_torchrl.imitation import expert_state_stats

    obs = torch.tensor([[1.0, 10.0, 0.0], [3.0, 10.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    loc, scale = expert_state_stats(Demonstrations(TensorDict({"observation": obs}, [4]), {}), True)
    assert loc.tolist() == [2.0, 10.0, 0.0]  # the two real states only; indicator loc 0
    assert scale[0].item() == pytest.approx(2 ** 0.5)
    assert scale[1].item() == 1.0 and scale[2].item() == 1.0  # constant entry; the indicator
    obs[0, 1] = 10.001  # nearly constant: magnified at most 1 / min_scale
    _, scale = expert_state_stats(Demonstrations(TensorDict({"observation": obs}, [4]), {}), True)
    assert scale[1].item() == pytest.approx(1e-2)


def test_export_policy_of_an_airl_checkpoint_keeps_the_absorbing_indicator(tmp_path, capsys):
    from airl_torchrl.cli import main
    from airl_torchrl.io import load_checkpoint

    trainer = build_imitation_run(tiny_cfg(tmp_path, trainer__total_steps=200), 0, tmp_path / "run")
    trainer.train()
    out = tmp_path / "exported.pt"
    assert main(["export-policy", "--checkpoint", str(tmp_path / "run" / "checkpoint.pt"),
                 "--out", str(out)]) == 0
    assert load_checkpoint(out)["absorbing"] is True
    capsys.readouterr()
    assert main(["evaluate", "--env", "PointMazeRight-v0", "--episodes", "1", "--policy", str(out)]) == 0
    assert json.loads(capsys.readouterr().out)["length"] == 100


def test_discriminator_optimizer_keeps_the_configured_fused_setting_on_load(tmp_path):
    trainer = build_imitation_run(tiny_cfg(tmp_path), 0, tmp_path / "run")
    opt = trainer.extra_state["discriminator_optimizer"]
    assert opt.param_groups[0]["fused"] is True  # agent.fused_optimizer=true (the default)
    saved = opt.state_dict()
    saved["param_groups"][0]["fused"] = None  # a checkpoint of a for-loop-Adam run
    opt.load_state_dict(saved)
    assert opt.param_groups[0]["fused"] is True
