"""SAC / TD3 / DDPG agents built on TorchRL's losses: what gets trained, when, and targets."""
import math
import pytest
import torch
from tensordict import TensorDict

from airl_torchrl import make_env
from airl_torchrl.agents import AgentConfig, agent_config_from_dict, load_policy, make_agent, save_policy

SMALL = dict(hidden=(32, 32))


@pytest.fixture(scope="module")
def env():
    return make_env("Pendulum-v1", seed=0)


def random_batch(env, n=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs_dim, act_dim = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    return TensorDict({
        "observation": torch.randn(n, obs_dim, generator=g),
        "action": torch.rand(n, act_dim, generator=g) * 4 - 2,
        ("next", "observation"): torch.randn(n, obs_dim, generator=g),
        ("next", "reward"): torch.randn(n, 1, generator=g),
        ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
        ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
    }, [n])


def flat(params):
    return torch.cat([p.detach().reshape(-1) for p in params.flatten_keys().values()]).clone()


@pytest.mark.parametrize("algo", ["sac", "td3", "ddpg"])
def test_update_trains_the_loss_parameters_and_the_policy_sees_them(env, algo):
    torch.manual_seed(0)
    agent = make_agent(env, AgentConfig(algorithm=algo, **SMALL))
    critic = agent.loss.qvalue_network_params if algo != "ddpg" else agent.loss.value_network_params
    actor0, critic0 = flat(agent.loss.actor_network_params), flat(critic)
    obs = env.reset()
    with torch.no_grad():
        a0 = agent.policy_eval(obs.clone())["action"].clone()
    agent.update(random_batch(env))
    assert not torch.equal(flat(critic), critic0)
    assert not torch.equal(flat(agent.loss.actor_network_params), actor0)
    with torch.no_grad():  # the evaluation/exploration actor shares the trained weights
        a1 = agent.policy_eval(obs.clone())["action"]
    assert not torch.allclose(a0, a1)


def test_sac_holds_two_stacked_q_networks(env):
    agent = make_agent(env, AgentConfig(algorithm="sac", **SMALL))
    w = next(iter(agent.loss.qvalue_network_params.flatten_keys().values()))
    assert w.shape[0] == 2  # twin critics, vmapped


@pytest.mark.parametrize("actor_every", [2, None])  # None: TD3's own delay, 2
def test_td3_actor_is_delayed(env, actor_every):
    torch.manual_seed(0)
    agent = make_agent(env, AgentConfig(algorithm="td3", actor_every=actor_every, **SMALL))
    snapshots = [flat(agent.loss.actor_network_params)]
    for i in range(4):
        agent.update(random_batch(env, seed=i))
        snapshots.append(flat(agent.loss.actor_network_params))
    changed = [not torch.equal(a, b) for a, b in zip(snapshots, snapshots[1:])]
    assert changed == [True, False, True, False]


@pytest.mark.parametrize("algorithm", ["sac", "ddpg"])
def test_sac_and_ddpg_update_the_actor_every_step_by_default(algorithm):
    assert AgentConfig(algorithm=algorithm).actor_period == 1
    assert AgentConfig(algorithm=algorithm, actor_every=2).actor_period == 2
    assert AgentConfig(algorithm="td3").actor_period == 2  # None: the algorithm's own


def test_soft_target_update_moves_targets_by_tau(env):
    torch.manual_seed(0)
    tau = 0.1
    agent = make_agent(env, AgentConfig(algorithm="sac", tau=tau, **SMALL))
    loss = agent.loss
    target0 = flat(loss.target_qvalue_network_params)
    agent.update(random_batch(env))
    online1 = flat(loss.qvalue_network_params)
    target1 = flat(loss.target_qvalue_network_params)
    torch.testing.assert_close(target1, (1 - tau) * target0 + tau * online1)


def test_fixed_and_learned_temperature(env):
    fixed = make_agent(env, AgentConfig(algorithm="sac", learn_alpha=False, alpha=0.2, **SMALL))
    learned = make_agent(env, AgentConfig(algorithm="sac", learn_alpha=True, alpha=0.2, **SMALL))
    b = random_batch(env)
    for _ in range(3):
        fixed.update(b)
        learned.update(b)
    assert float(fixed.loss.log_alpha.exp()) == pytest.approx(0.2)
    assert float(learned.loss.log_alpha.exp()) != pytest.approx(0.2, abs=1e-6)
    # target entropy is -|A|
    assert float(learned.loss.target_entropy) == -env.action_spec.shape[-1]


@pytest.mark.parametrize("sac_loss", ["torchrl", "fast"])
def test_target_entropy_and_temperature_floor(env, sac_loss):
    # a target entropy far below any reachable one drives alpha down: fast with a large alpha_lr
    kw = dict(algorithm="sac", alpha=0.2, alpha_lr=0.5, target_entropy=-100.0, sac_loss=sac_loss, **SMALL)
    free = make_agent(env, AgentConfig(**kw))
    floored = make_agent(env, AgentConfig(min_alpha=0.1, **kw))
    assert float(free.loss.target_entropy) == -100.0
    b = random_batch(env)
    for _ in range(5):
        free.update(b)
        out = floored.update(b)
    assert float(free.loss.log_alpha.detach().exp()) < 0.05
    # the alpha used in the losses is held at the floor
    assert float(out["alpha"]) == pytest.approx(0.1, rel=1e-5)


@pytest.mark.parametrize("sac_loss", ["torchrl", "fast"])
def test_target_entropy_schedule(env, sac_loss):
    # 0 until update 2, linear to -|A| at update 6, then held; the loss uses the scheduled value
    cfg = AgentConfig(algorithm="sac", target_entropy=0.0, target_entropy_final="auto",
                      target_entropy_anneal=(2, 6), sac_loss=sac_loss, **SMALL)
    agent = make_agent(env, cfg)
    n_act = env.action_spec.shape[-1]
    b = random_batch(env)
    seen = []
    for _ in range(8):
        agent.update(b)
        seen.append(float(agent.loss.target_entropy))
    expected = [0.0, 0.0, 0.0, -0.25 * n_act, -0.5 * n_act, -0.75 * n_act, -n_act, -n_act]
    assert seen == pytest.approx(expected)
    # a resumed agent continues the schedule from its restored update counter
    resumed = make_agent(env, cfg)
    state = agent.state_dict_full()
    resumed.load_state_dict_full(state)
    assert resumed.scheduled_target_entropy() == pytest.approx(-n_act)
    agent.num_updates = 4
    assert agent.scheduled_target_entropy() == pytest.approx(-0.5 * n_act)
    # the alpha loss follows the schedule: a start far above the reachable entropy raises alpha
    # (Adam steps of +alpha_lr), the scheduled final target far below it lowers alpha
    kw = dict(algorithm="sac", target_entropy=100.0, alpha_lr=0.5, sac_loss=sac_loss, **SMALL)
    const = make_agent(env, AgentConfig(**kw))
    low = make_agent(env, AgentConfig(target_entropy_final=-100.0, target_entropy_anneal=(0, 0), **kw))
    for _ in range(3):
        low.update(b)
        const.update(b)
    assert float(const.loss.log_alpha) > math.log(0.2) + 1.0
    assert float(low.loss.log_alpha) < math.log(0.2) - 1.0


@pytest.mark.parametrize("sac_loss", ["torchrl", "fast"])
def test_lr_schedule(env, sac_loss):
    # lr 1e-3 until update 2, linear to 1e-4 at update 5, then held, on the actor and critic
    # optimizers; the temperature's lr stays; Adam's first steps move each weight by ~lr
    cfg = AgentConfig(algorithm="sac", lr=1e-3, alpha_lr=3e-4, lr_final=1e-4, lr_anneal=(2, 5),
                      sac_loss=sac_loss, **SMALL)
    agent = make_agent(env, cfg)
    groups = {g.name: g.optimizer for g in agent.groups}
    b = random_batch(env)
    seen = []
    for _ in range(7):
        agent.update(b)
        seen.append((groups["actor"].param_groups[0]["lr"], groups["critic"].param_groups[0]["lr"]))
    expected = [1e-3, 1e-3, 1e-3, 7e-4, 4e-4, 1e-4, 1e-4]
    assert [a for a, _ in seen] == pytest.approx(expected)
    assert [c for _, c in seen] == pytest.approx(expected)
    assert groups["alpha"].param_groups[0]["lr"] == pytest.approx(3e-4)
    # the step size follows: after the schedule a critic step is ~10x smaller than at the start
    def critic_weights(a):
        opt = next(g.optimizer for g in a.groups if g.name == "critic")
        return torch.cat([p.detach().flatten().clone() for p in opt.param_groups[0]["params"]])
    fresh = make_agent(env, cfg)
    w0 = critic_weights(fresh); fresh.update(b); first_step = critic_weights(fresh) - w0
    w0 = critic_weights(agent); agent.update(b); late_step = critic_weights(agent) - w0
    assert 0.05 < float(late_step.abs().max() / first_step.abs().max()) < 0.2
    # a resumed agent's optimizers come back with the saved lr; the schedule overrides it
    resumed = make_agent(env, AgentConfig(**{**cfg.__dict__, "lr_final": 5e-4, "lr_anneal": (0, 0)}))
    resumed.load_state_dict_full(agent.state_dict_full())
    resumed.update(b)
    rg = {g.name: g.optimizer for g in resumed.groups}
    assert rg["actor"].param_groups[0]["lr"] == pytest.approx(5e-4)


@pytest.mark.parametrize("bad, match", [
    (dict(algorithm="ppo"), "unknown algorithm"),
    (dict(lr_final=1e-4), "go together"),
    (dict(lr_anneal=(0, 10)), "go together"),
    (dict(lr_final=0.0, lr_anneal=(0, 10)), "lr_final must be positive"),
    (dict(lr_final=1e-4, lr_anneal=(10, 5)), "begin <= end"),
    (dict(target_entropy_final=-2.0), "go together"),
    (dict(target_entropy_anneal=(0, 10)), "go together"),
    (dict(target_entropy_final="low", target_entropy_anneal=(0, 10)), "target_entropy_final"),
    (dict(target_entropy_final=-2.0, target_entropy_anneal=(10, 5)), "begin <= end"),
    (dict(target_entropy_final=-2.0, target_entropy_anneal=(0, 5), learn_alpha=False),
     "learned temperature"),
    (dict(lr=0.0), "lr must be positive"),
    (dict(lr=-1e-3), "lr must be positive"),
    (dict(gamma=1.0), "gamma"),
    (dict(actor_every=0), "actor_every"),
    (dict(tau=2.0), r"tau must be in \(0, 1\]"),
    (dict(alpha=0.0, learn_alpha=False), "alpha must be positive"),
    (dict(hidden=256), r"hidden must be a list of hidden-layer widths.*got 256"),
    (dict(hidden=[16, "abc"]), r"hidden must be a list.*'abc'"),
    (dict(dr_hidden=[400, 0]), "dr_hidden must be a list"),
    (dict(target_entropy="high"), "target_entropy"),
    (dict(min_alpha=0.5, alpha=0.2), "min_alpha"),
])
def test_bad_agent_config_is_rejected(bad, match):
    with pytest.raises(ValueError, match=match):
        AgentConfig(**bad)


def test_unknown_agent_option_is_rejected():
    with pytest.raises(ValueError, match="agent.learning_rate: Key 'learning_rate' not in 'AgentConfig'"):
        agent_config_from_dict({"algorithm": "sac", "learning_rate": 1e-3})


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_policy_artifact_round_trip(env, algo, tmp_path):
    agent = make_agent(env, AgentConfig(algorithm=algo, **SMALL))
    save_policy(tmp_path / "p.pt", agent, "Pendulum-v1", env, seed=3)
    actor = load_policy(tmp_path / "p.pt", env)
    obs = env.reset()
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        torch.testing.assert_close(actor(obs.clone())["action"],
                                   agent.policy_eval(obs.clone())["action"])
    assert actor.metadata["seed"] == 3


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a GPU")
def test_a_cpu_policy_artifact_acts_on_a_gpu_env(env, tmp_path):
    """load_policy builds the actor on the env's device (the transfer recipe evaluates the
    imitation policy on the target env, on the run's device)."""
    from airl_torchrl.evaluation import evaluate

    agent = make_agent(env, AgentConfig(algorithm="sac", **SMALL))
    save_policy(tmp_path / "p.pt", agent, "Pendulum-v1", env)
    gpu_env = make_env("Pendulum-v1", seed=0, device="cuda")
    actor = load_policy(tmp_path / "p.pt", gpu_env)
    assert next(actor.parameters()).device.type == "cuda"
    assert next(load_policy(tmp_path / "p.pt", gpu_env, device="cpu").parameters()).device.type == "cpu"
    assert torch.isfinite(torch.tensor(evaluate(gpu_env, actor, 1)["return"]))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a GPU")
@pytest.mark.parametrize("algo", ["td3", "ddpg"])
def test_exploration_noise_is_drawn_on_the_gpu(algo):
    gpu_env = make_env("Pendulum-v1", seed=0, device="cuda")
    agent = make_agent(gpu_env, AgentConfig(algorithm=algo, **SMALL))
    assert all(b.device.type == "cuda" for b in agent.policy_explore.buffers())
    td = agent.policy_explore(gpu_env.reset())
    assert td["action"].device.type == "cuda"


def test_policy_artifact_rejects_env_with_other_shapes(env, tmp_path):
    agent = make_agent(env, AgentConfig(algorithm="sac", **SMALL))
    save_policy(tmp_path / "p.pt", agent, "Pendulum-v1", env)
    with pytest.raises(ValueError, match=r"Pendulum-v1.*\(3,\).*\(2,\)|shapes"):
        load_policy(tmp_path / "p.pt", make_env("PointMazeLeft-v0"))
