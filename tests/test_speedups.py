"""Every speed lever of docs/concepts/performance.md (fused Adam, torch.compile, FastSACLoss) gives the
plain path's numbers on fixed batches. No timing here: timing is the benchmark's job."""
import pytest
import torch

from airl_torchrl import make_env
from airl_torchrl.agents import AgentConfig, make_agent
from airl_torchrl.data import make_replay_buffer


def _agent_and_batch(seed=0, **overrides):
    torch.manual_seed(seed)
    env = make_env("Pendulum-v1", seed=seed)
    agent = make_agent(env, AgentConfig(hidden=(32, 32), **overrides))
    torch.manual_seed(1)
    data = env.rollout(300, break_when_any_done=False)
    rb = make_replay_buffer(1000, 64)
    rb.extend(data)
    torch.manual_seed(2)
    return agent, [rb.sample().clone() for _ in range(3)]


def _run(agent, batches, seed=3):
    """Losses of each update and the parameter change of all updates together."""
    p0 = torch.cat([p.detach().reshape(-1) for p in agent.loss.parameters()])
    torch.manual_seed(seed)  # SAC's actions are sampled: the same noise on both paths
    losses = [agent.update(b.clone()) for b in batches]
    params = torch.cat([p.detach().reshape(-1) for p in agent.loss.parameters()])
    return losses, params - p0


def _compare(fast, plain, atol, keys=("loss_actor", "loss_qvalue"), step_rtol=None):
    """Same losses within ``atol``; the same parameter *change* within ``step_rtol`` of its norm
    (the change is ~1e-3 per entry: comparing parameters themselves could not fail)."""
    (lf, df), (lp, dp) = fast, plain
    for a, b in zip(lf, lp):
        for k in keys:
            assert torch.allclose(a[k], b[k], rtol=atol, atol=atol), (k, a[k], b[k])
    assert dp.norm() > 0
    assert (df - dp).norm() <= (step_rtol or atol) * dp.norm(), float((df - dp).norm() / dp.norm())


@pytest.mark.parametrize("algorithm", ["sac", "td3"])
def test_fused_adam_gives_the_plain_updates(algorithm):
    plain = _run(*_agent_and_batch(algorithm=algorithm, fused_optimizer=False))
    fused = _run(*_agent_and_batch(algorithm=algorithm, fused_optimizer=True))
    _compare(fused, plain, 1e-5, step_rtol=1e-4)  # equal up to float rounding, not bitwise


@pytest.fixture
def eager_rng():
    """Compiled code draws SAC's action noise from its own RNG unless told to use eager's
    (inductor's own config patcher: a monkeypatched attribute does not survive its undo)."""
    import torch._inductor.config as inductor_config

    with inductor_config.patch(fallback_random=True):
        yield


def test_compiled_update_gives_the_eager_losses_and_parameters(eager_rng):
    from torch._dynamo.utils import counters

    torch._dynamo.reset()  # a graph cached by another test would not be counted
    counters.clear()
    plain = _run(*_agent_and_batch(fused_optimizer=False, sac_loss="torchrl"))
    assert not counters["stats"]["unique_graphs"]
    compiled = _run(*_agent_and_batch(fused_optimizer=False, sac_loss="torchrl", compile=True))
    assert counters["stats"]["unique_graphs"] >= 1  # the update did run through dynamo
    _compare(compiled, plain, 1e-4, step_rtol=1e-3)






def test_resuming_keeps_the_configured_fused_setting():
    saved, _ = _agent_and_batch(fused_optimizer=False)
    state = saved.state_dict_full()
    agent, _ = _agent_and_batch(fused_optimizer=True)
    agent.load_state_dict_full(state)
    assert all(group["fused"] for g in agent.groups for group in g.optimizer.param_groups)


def _with_terminal_steps(batches):
    """Pendulum never terminates: mark some transitions terminal so y's (1 - d) is exercised."""
    out = []
    for i, b in enumerate(batches):
        b = b.clone()
        b["next", "terminated"][i::4] = True
        out.append(b)
    return out


@pytest.mark.parametrize("learn_alpha", [True, False])
def test_fast_sac_loss_gives_sacloss_losses_and_updates(learn_alpha):
    from airl_torchrl.objectives.sac_fast import FastSACLoss

    agent, batches = _agent_and_batch(learn_alpha=learn_alpha, fused_optimizer=False,
                                      sac_loss="torchrl")
    fast_agent, _ = _agent_and_batch(learn_alpha=learn_alpha, fused_optimizer=False,
                                     sac_loss="fast")
    assert isinstance(fast_agent.loss, FastSACLoss) and not isinstance(agent.loss, FastSACLoss)
    batches = _with_terminal_steps(batches)
    assert any(b["next", "terminated"].any() for b in batches)
    # Pendulum's bounds are [-2, 2]: the affine part of the squashing is exercised too
    plain, fast = _run(agent, batches), _run(fast_agent, batches)
    keys = ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")
    _compare(fast, plain, 1e-5, keys=keys, step_rtol=1e-4)


def test_fast_sac_loss_target_by_hand():
    """y = r + gamma (1 - d) min_i[Q'_i(s', a') - alpha log pi(a'|s')] with a hand-drawn a'."""
    agent, batches = _agent_and_batch(sac_loss="fast")
    loss, b = agent.loss, _with_terminal_steps(batches)[0]
    torch.manual_seed(5)
    eps_next = torch.randn(b.shape[0], 1)
    torch.manual_seed(5)
    out = loss(b.clone())
    with torch.no_grad():
        a_next, lp_next = loss.policy(b["next", "observation"], eps_next)
        q_next = loss.q_values(b["next", "observation"], a_next, loss.target_qvalue_network_params)
        alpha = loss.log_alpha.exp()
        y = (b["next", "reward"].squeeze(-1) + 0.99 * (~b["next", "terminated"].squeeze(-1)).float()
             * (q_next - alpha * lp_next).min(0)[0])
        q = loss.q_values(b["observation"], b["action"], loss.qvalue_network_params)
    assert torch.allclose(out["loss_qvalue"], (q - y).pow(2).sum(0).mean(), atol=1e-5)


def test_fast_and_torchrl_sac_checkpoints_are_interchangeable():
    agent, _ = _agent_and_batch(sac_loss="torchrl")
    fast, _ = _agent_and_batch(seed=7, sac_loss="fast")
    fast.load_state_dict_full(agent.state_dict_full())
    for (k, a), b in zip(agent.loss.state_dict().items(), fast.loss.state_dict().values()):
        assert torch.equal(a, b), k


def test_fast_sac_loss_refuses_networks_it_cannot_read():
    from airl_torchrl.modules.networks import make_qvalue, make_tanh_gaussian_actor
    from airl_torchrl.objectives.sac_fast import FastSACLoss

    env = make_env("Pendulum-v1")
    obs, act = env.observation_spec["observation"], env.action_spec_unbatched
    actor = make_tanh_gaussian_actor(obs, act, hidden=(8,), activation="tanh")
    qvalue = make_qvalue(obs, act, hidden=(8,), activation="tanh")
    loss = FastSACLoss(actor, qvalue, activation="tanh", action_spec=act)  # matches: accepted
    from torchrl.objectives import ValueEstimators

    with pytest.raises(ValueError, match="TD\\(0\\) target only"):
        loss.make_value_estimator(ValueEstimators.TDLambda)
    with pytest.raises(ValueError, match="differs from the TorchRL module"):
        FastSACLoss(actor, qvalue, activation="relu", action_spec=act)


def test_fast_sac_loss_reads_batches_as_sacloss_does():
    """FastSACLoss as a drop-in for SACLoss: a collector's [2, 8] batch gives the flat batch's
    losses, obs_key is the actor's own, a missing entry is named, and an MCP actor is refused
    in one line."""

    from airl_torchrl.modules import make_mcp_actor
    from airl_torchrl.modules.networks import make_qvalue, make_tanh_gaussian_actor
    from airl_torchrl.objectives.sac_fast import FastSACLoss

    agent, batches = _agent_and_batch(sac_loss="fast")
    loss, flat = agent.loss, _with_terminal_steps(batches)[0]
    keys = ("loss_actor", "loss_qvalue", "loss_alpha", "entropy")

    def losses(call, batch):
        torch.manual_seed(5)
        out = call(batch.clone())
        return torch.stack([out[k] for k in keys])

    torch.testing.assert_close(losses(loss, flat.reshape(2, -1)), losses(loss, flat))
    one = losses(loss, flat[0])  # one unbatched transition is a batch of one
    torch.testing.assert_close(one, losses(loss, flat[:1]))
    missing = flat.clone()
    del missing["next", "terminated"]
    with pytest.raises(KeyError, match="next/terminated"):
        loss(missing)
    env = make_env("Pendulum-v1")
    obs, act = env.observation_spec["observation"], env.action_spec_unbatched
    q = make_qvalue(obs, act, hidden=(8,), obs_key="obs")
    assert FastSACLoss(make_tanh_gaussian_actor(obs, act, hidden=(8,), obs_key="obs"), q,
                       action_spec=act).obs_key == "obs"
    mcp = make_mcp_actor(obs, act, num_primitives=2, trunk=(8,), gating=(8,))
    with pytest.raises(ValueError, match="needs the MLP actor"):
        FastSACLoss(mcp, make_qvalue(obs, act, hidden=(8,)), action_spec=act)


def test_mcp_actor_keeps_torchrl_sacloss():
    from torchrl.objectives import SACLoss

    from airl_torchrl.objectives.sac_fast import FastSACLoss

    env = make_env("Pendulum-v1")
    agent = make_agent(env, AgentConfig(hidden=(16, 16), actor="mcp", mcp_primitives=2,
                                        sac_loss="fast"))
    assert isinstance(agent.loss, SACLoss) and not isinstance(agent.loss, FastSACLoss)
    with pytest.raises(ValueError, match="sac_loss"):
        AgentConfig(sac_loss="quick")


def test_fast_sac_loss_compiles_and_gives_the_eager_numbers(eager_rng):
    from torch._dynamo.utils import counters

    torch._dynamo.reset()
    counters.clear()
    eager = _run(*_agent_and_batch(fused_optimizer=False, sac_loss="fast"))
    compiled = _run(*_agent_and_batch(fused_optimizer=False, sac_loss="fast", compile=True))
    assert counters["stats"]["unique_graphs"] >= 1
    _compare(compiled, eager, 1e-4, step_rtol=1e-3)



def test_fast_sac_loss_leaves_the_rng_stream_alone():
    """A run with either SAC loss draws the same exploration noise for the same seed."""
    draws = []
    for sac_loss in ("torchrl", "fast"):
        torch.manual_seed(0)
        make_agent(make_env("Pendulum-v1"), AgentConfig(hidden=(16, 16), sac_loss=sac_loss))
        draws.append(torch.rand(3))
    assert torch.equal(*draws)


def test_fast_log_prob_is_the_actors_tanh_normal_density():
    """FastSACLoss.log_prob (closed form, for AIRL's log pi) equals the TorchRL actor's
    TanhNormal.log_prob on actions spread over Pendulum's [-2, 2], near the bounds included,
    also after an update (the loss' actor parameters are the module's)."""
    from airl_torchrl.objectives import AIRLLoss

    agent, batches = _agent_and_batch(sac_loss="fast")
    airl = AIRLLoss(torch.nn.Identity(), agent.policy_eval, action_low=-2.0, action_high=2.0)
    obs = batches[0]["observation"][:9]
    act = torch.tensor([-2.0, -1.9999, -1.5, -0.3, 0.0, 0.7, 1.2, 1.9999, 2.0]).unsqueeze(-1)
    for _ in range(2):
        ref = airl.log_pi(obs, act)  # the TanhNormal path (no policy_log_prob)
        clamped = act.clamp(airl.action_min, airl.action_max)
        mine = agent.loss.log_prob(obs, clamped).unsqueeze(-1)
        assert torch.isfinite(ref).all() and ref.std() > 0.5  # the bounds matter
        assert torch.allclose(mine, ref, atol=1e-4, rtol=1e-5), (mine - ref).abs().max()
        agent.update(batches[1].clone())
    with pytest.raises(RuntimeError):  # wrong observation width: no silent broadcasting
        agent.loss.log_prob(torch.zeros(2, 5), torch.zeros(2, 1))
    # any batch shape, as TanhNormal takes
    lp = agent.loss.log_prob(obs[:8].reshape(2, 4, 3), clamped[:8].reshape(2, 4, 1))
    assert lp.shape == (2, 4) and torch.allclose(lp.flatten(), agent.loss.log_prob(obs[:8], clamped[:8]))


def test_airl_loss_with_the_closed_form_log_pi_gives_the_same_losses():
    from tensordict import TensorDict

    from airl_torchrl.modules import AIRLDiscriminator
    from airl_torchrl.objectives import AIRLLoss

    agent, batches = _agent_and_batch(sac_loss="fast")
    torch.manual_seed(0)
    disc = AIRLDiscriminator(3, 1, gamma=0.99)
    plain = AIRLLoss(disc, agent.policy_eval, action_low=-2.0, action_high=2.0)
    fast = AIRLLoss(disc, agent.policy_eval, action_low=-2.0, action_high=2.0,
                    policy_log_prob=agent.loss.log_prob)
    batch = TensorDict({"expert": batches[0][:32], "policy": batches[1][:32]}, [])
    outs = []
    for loss in (plain, fast):
        torch.manual_seed(4)  # the gradient penalty's interpolation
        outs.append(loss(batch.clone()))
    for k in ("loss_discriminator", "loss_gradient_penalty", "d_expert", "d_policy"):
        assert torch.allclose(outs[0][k], outs[1][k], atol=1e-4, rtol=1e-4), k


def _disc_batch(obs_dim=3, act_dim=2, n=16, absorbing=False, seed=0):
    from tensordict import TensorDict

    torch.manual_seed(seed)
    def half():
        obs = torch.randn(n, obs_dim)
        if absorbing:  # a few absorbing states (zeros, indicator 1) on both sides
            obs[:3] = 0.0
            obs[:3, -1] = 1.0
        return TensorDict({"observation": obs, "action": torch.rand(n, act_dim) * 2 - 1,
                           ("next", "observation"): torch.randn(n, obs_dim),
                           ("next", "terminated"): torch.rand(n, 1) < 0.3}, [n])
    return TensorDict({"expert": half(), "policy": half()}, [])


def _discriminator_loss(kind, fast_actor, gp_weight=10.0):
    """(loss, absorbing) of a small AIRL ("airl_state", "airl_state_action",
    "airl_normalised_absorbing", "airl_relu", "airl_elu") or DAC ("dac") discriminator, seeded
    weights."""
    from airl_torchrl.modules import AIRLDiscriminator, DACDiscriminator
    from airl_torchrl.objectives import AIRLLoss, DACLoss

    torch.manual_seed(0)
    absorbing = kind == "airl_normalised_absorbing"
    if kind == "dac":
        return DACLoss(DACDiscriminator(3, 1, hidden=(8, 8)), gp_weight=gp_weight), absorbing
    disc = AIRLDiscriminator(3, 1, 0.9, hidden=(8, 8), absorbing=absorbing,
                             reward_input="state_action" if kind == "airl_state_action" else "state",
                             activation=kind[5:] if kind in ("airl_relu", "airl_elu") else "tanh",
                             normalize_obs=absorbing)
    if absorbing:
        disc.set_obs_normalization(torch.tensor([0.1, -0.2, 0.0]), torch.tensor([0.5, 2.0, 1.0]))
    return AIRLLoss(disc, fast_actor.policy_eval, gp_weight=gp_weight, action_low=-2.0,
                    action_high=2.0, policy_log_prob=fast_actor.loss.log_prob), absorbing


def _double_backward_penalty(loss, batch):
    """The penalty as autograd's create_graph=True double backward would give it, from the
    loss' own pieces (the reference for torch.func.grad's)."""
    _, inputs_e, term_e, inputs_p, term_p, _ = loss._halves(batch)
    alpha = torch.rand(inputs_e[0].shape[0], 1)
    terminated = torch.where(alpha > 0.5, term_e, term_p)
    mix = [(alpha * xe + (1 - alpha) * xp).detach().requires_grad_(True)
           for xe, xp in zip(inputs_e, inputs_p)]
    score = loss.discriminator.score(*mix, terminated)
    grads = torch.autograd.grad(score.sum(), mix, create_graph=True, allow_unused=True)
    scales = (loss.discriminator.input_scales(*mix) if hasattr(loss.discriminator, "input_scales")
              else (1.0,) * len(mix))
    norm = torch.sqrt(sum((g * s).pow(2).sum(-1) for g, s in zip(grads, scales)
                          if g is not None) + 1e-12)
    return loss.gp_weight * (norm - 1).pow(2).mean()


def _penalty_grads(loss, gp):
    params = list(loss.discriminator.parameters())
    grads = torch.autograd.grad(gp, params, allow_unused=True)  # output biases do not enter it
    return [torch.zeros_like(p) if g is None else g for p, g in zip(params, grads)]


@pytest.mark.parametrize("kind", ["airl_state", "airl_state_action", "airl_normalised_absorbing",
                                  "airl_relu", "airl_elu", "dac"])
def test_gradient_penalty_is_autograds_double_backward(kind, fast_actor):
    """torch.func.grad's input gradient of f (or of DAC's MLP) gives autograd's double-backward
    penalty and the same gradients of the penalty with respect to every D parameter."""
    loss, absorbing = _discriminator_loss(kind, fast_actor)
    batch = _disc_batch(3, 1, absorbing=absorbing)
    torch.manual_seed(4)  # the penalty's interpolation weights
    gp = loss(batch.clone())["loss_gradient_penalty"]
    torch.manual_seed(4)
    ref = _double_backward_penalty(loss, batch.clone())
    assert ref > 0.1  # a penalty far from 0: the comparison means something
    torch.testing.assert_close(gp, ref, rtol=1e-5, atol=1e-6)
    for a, b in zip(_penalty_grads(loss, gp), _penalty_grads(loss, ref)):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


@pytest.fixture(scope="module")
def fast_actor():
    return _agent_and_batch(sac_loss="fast")[0]



@pytest.mark.parametrize("activation", ["tanh", "elu"])
def test_compiled_discriminator_update_gives_the_eager_losses_and_parameters(eager_rng, fast_actor,
                                                                             activation):
    """The compiled update, gradient penalty included, against the eager one."""
    from tensordict import TensorDict

    from airl_torchrl.imitation import DiscriminatorUpdate
    from airl_torchrl.modules import AIRLDiscriminator
    from airl_torchrl.objectives import AIRLLoss

    class Batches:  # expert and policy halves in a fixed order, for both runs
        def __init__(self, side):
            self.side, self.i = side, 0
            self.storage = self
        def sample(self, n):
            self.i += 1
            return _disc_batch(3, 1, n, seed=self.i)[self.side]
        def __getitem__(self, idx):
            return self.sample(len(idx))
        def __len__(self):
            return 1000

    runs = []
    for compile in (False, True):
        torch.manual_seed(0)
        disc = AIRLDiscriminator(3, 1, 0.9, hidden=(8, 8), activation=activation)
        loss = AIRLLoss(disc, fast_actor.policy_eval, action_low=-2.0, action_high=2.0,
                        policy_log_prob=fast_actor.loss.log_prob)
        update = DiscriminatorUpdate(loss, torch.optim.Adam(disc.parameters(), lr=1e-2), Batches("expert"),
                                     Batches("policy"), 16, compile=compile)
        p0 = torch.cat([p.detach().reshape(-1) for p in disc.parameters()])
        torch.manual_seed(5)
        outs = [update() for _ in range(3)]
        runs.append((outs, torch.cat([p.detach().reshape(-1) for p in disc.parameters()]) - p0))
    (eager, d_eager), (compiled, d_compiled) = runs
    for a, b in zip(eager, compiled):
        assert isinstance(b, TensorDict)
        for k in ("loss_discriminator", "loss_gradient_penalty", "d_expert", "d_policy"):
            assert torch.allclose(a[k], b[k], rtol=1e-4, atol=1e-5), (k, a[k], b[k])
    assert d_eager.norm() > 0 and (d_compiled - d_eager).norm() <= 1e-3 * d_eager.norm()





