"""FastSACLoss.forward_backward (``agent.backward=manual``): the hand-derived gradients are
autograd's gradients of the same losses, parameter by parameter, on fixed batches."""
import pytest
import torch

from airl_torchrl import make_env
from airl_torchrl.agents import AgentConfig, make_agent
from airl_torchrl.transforms import AbsorbingState
from tests.test_speedups import (  # noqa: F401  (eager_rng, fast_actor: fixtures)
    _agent_and_batch,
    _compare,
    _disc_batch,
    _discriminator_loss,
    _run,
    _with_terminal_steps,
    eager_rng,
    fast_actor,
)

KEYS = ("loss_actor", "loss_qvalue", "loss_alpha")


def _trainable(loss):
    return [(k, p) for k, p in loss.named_parameters() if p.requires_grad]


def _autograd_and_manual(loss, batch, dtype=torch.float32, keys=KEYS, seed=3):
    """(losses, grads) of autograd on loss(batch) and of loss.forward_backward, same noise."""
    params = _trainable(loss)
    for _, p in params:
        p.grad = None
    torch.manual_seed(seed)
    ref = loss(batch.clone())
    sum(ref[k] for k in keys).backward()
    ref_grads = {k: p.grad.clone() for k, p in params if p.grad is not None}
    for _, p in params:
        p.grad = None
    torch.manual_seed(seed)
    out = loss.forward_backward(batch.clone(), keys, dtype)
    grads = {k: p.grad for k, p in params if p.grad is not None}
    return ref.detach(), ref_grads, out, grads


def _absorbing_norm_agent_and_batch():
    """Pendulum with the absorbing indicator and normalised inputs; a few absorbing rows."""
    torch.manual_seed(0)
    env = make_env("Pendulum-v1", transforms=[AbsorbingState()])
    cfg = AgentConfig(hidden=(32, 32), sac_loss="fast", obs_loc=(0.1, -0.2, 0.3, 0.0),
                      obs_scale=(0.5, 2.0, 4.0, 1.0))
    agent = make_agent(env, cfg)
    torch.manual_seed(1)
    data = env.rollout(64, break_when_any_done=False)
    absorbing = torch.tensor([0.0, 0.0, 0.0, 1.0])
    data["observation"][::5] = absorbing
    data["next", "observation"][::7] = absorbing
    return agent, data


@pytest.mark.parametrize("case", ["relu", "tanh", "normalised_absorbing", "saturated_actions"])
def test_manual_gradients_are_autograds(case):
    if case == "normalised_absorbing":
        agent, batch = _absorbing_norm_agent_and_batch()
    else:
        agent, batches = _agent_and_batch(sac_loss="fast",
                                          activation="tanh" if case == "tanh" else "relu")
        batch = _with_terminal_steps(batches)[0]
    loss = agent.loss
    if case == "saturated_actions":
        # mu ~ 9: tanh(z) sits on the clamp at the bound for most samples, where only log pi
        # passes gradient to mu (the action's path, the clamp's mask times 1 - tanh^2 ~ 1e-6,
        # is below this test's resolution: the regime is checked, not the mask alone)
        with torch.no_grad():
            dict(_trainable(loss))["actor_network_params.module.0.module.0.4.bias"][0] = 9.0
    ref, ref_grads, out, grads = _autograd_and_manual(loss, batch)
    for k in (*KEYS, "entropy", "alpha"):
        assert torch.allclose(out[k], ref[k], rtol=1e-5, atol=1e-6), (k, out[k], ref[k])
    assert grads.keys() == ref_grads.keys() and len(grads) == len(_trainable(loss))
    for k, g in ref_grads.items():
        assert g.abs().max() > 0, k
        err = float((grads[k] - g).norm() / g.norm())
        assert err < 1e-5, (k, err)
    if case == "saturated_actions":
        t = torch.tanh(loss.gaussian(batch["observation"])[0])
        assert (t.abs() > 1 - 1e-6).float().mean() > 0.5  # most actions sat on the clamp


def test_manual_gradients_accumulate_like_backward(fast_actor):
    """Two calls without zeroing add up, as two backward() calls do (SAC and D)."""
    agent, batches = _agent_and_batch(sac_loss="fast")
    loss_d, _ = _discriminator_loss("airl_state", fast_actor)
    for loss, params, batch, seed in (
            (agent.loss, [p for _, p in _trainable(agent.loss)], batches[0], 3),
            (loss_d, list(loss_d.discriminator.parameters()), _disc_batch(3, 1), 4)):
        torch.manual_seed(seed)
        loss.forward_backward(batch.clone())
        once = [p.grad.clone() for p in params]
        torch.manual_seed(seed)  # the same noise again, onto the gradients already there
        loss.forward_backward(batch.clone())
        for p, g in zip(params, once):
            assert g.abs().max() > 0 and torch.allclose(p.grad, 2 * g, rtol=1e-6, atol=1e-8)


def test_manual_backward_sets_only_the_due_gradients():
    """TD3-style delayed actor (actor_every=2): a critic-only step leaves the actor's and the
    temperature's gradients unset, as autograd on loss_qvalue alone does."""
    agent, batches = _agent_and_batch(sac_loss="fast")
    loss = agent.loss
    ref, ref_grads, out, grads = _autograd_and_manual(loss, batches[0], keys=("loss_qvalue",))
    assert grads.keys() == ref_grads.keys()
    assert all(k.startswith("qvalue_network_params") for k in grads)
    assert loss.log_alpha.grad is None
    for k, g in ref_grads.items():
        assert float((grads[k] - g).norm() / g.norm()) < 1e-5, k


@pytest.mark.parametrize("learn_alpha", [True, False])
def test_manual_backward_agent_gives_the_autograd_updates(learn_alpha):
    """Three whole updates (Adam, target update, temperature) through ``agent.backward``."""
    kw = dict(sac_loss="fast", learn_alpha=learn_alpha, fused_optimizer=False, actor_every=2)
    autograd_agent, batches = _agent_and_batch(**kw)
    manual_agent, _ = _agent_and_batch(backward="manual", **kw)
    assert manual_agent.manual_backward and not autograd_agent.manual_backward
    batches = _with_terminal_steps(batches)
    _compare(_run(manual_agent, batches), _run(autograd_agent, batches), 1e-5,
             keys=("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"), step_rtol=1e-4)


def test_manual_backward_in_bf16_stays_within_autocasts_error():
    """bf16 hidden layers: the gradients move off fp32 by bf16's rounding, no more than bf16
    autocast of the autograd path moves them (losses: output layers stay fp32)."""
    agent, batches = _agent_and_batch(sac_loss="fast")
    loss, batch = agent.loss, _with_terminal_steps(batches)[0]
    ref, ref_grads, out, grads = _autograd_and_manual(loss, batch, dtype=torch.bfloat16)
    params = _trainable(loss)
    for _, p in params:
        p.grad = None
    torch.manual_seed(3)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        auto = loss(batch.clone())
    sum(auto[k] for k in KEYS).backward()
    auto_err = max(float((p.grad - ref_grads[k]).norm() / ref_grads[k].norm()) for k, p in params)
    manual_err = max(float((grads[k] - g).norm() / g.norm()) for k, g in ref_grads.items())
    assert 0 < manual_err < 0.1 and manual_err <= 1.5 * auto_err, (manual_err, auto_err)
    for k in KEYS:
        assert torch.allclose(out[k], ref[k], rtol=2e-2, atol=2e-2), (k, out[k], ref[k])


def test_manual_backward_options_and_errors():
    with pytest.raises(ValueError, match="backward must be"):
        AgentConfig(backward="symbolic")
    env = make_env("Pendulum-v1")
    # what it cannot derive falls back to autograd, with a warning (manual is the default)
    for kw, match in ((dict(activation="elu"), "activation='elu'"),
                      (dict(loss_function="smooth_l1"), "loss_function='smooth_l1'")):
        with pytest.warns(UserWarning, match=match):
            cfg = AgentConfig(hidden=(8, 8), sac_loss="fast", backward="manual", **kw)
        assert not cfg.uses_manual_backward and not make_agent(env, cfg).manual_backward
    # where FastSACLoss is not used (TD3, the MCP actor, SACLoss) autograd runs, silently
    for kw in (dict(algorithm="td3"), dict(actor="mcp", mcp_primitives=2, sac_loss="fast"),
               dict(sac_loss="torchrl")):
        assert not make_agent(env, AgentConfig(hidden=(8, 8), backward="manual", **kw)).manual_backward
    assert make_agent(env, AgentConfig(hidden=(8, 8), sac_loss="fast", backward="manual")).manual_backward
    # the loss itself refuses what it cannot derive
    agent = make_agent(env, AgentConfig(hidden=(8, 8), sac_loss="fast", activation="elu"))
    with pytest.raises(ValueError, match="relu or tanh"):
        agent.loss.forward_backward(_agent_and_batch()[1][0])


def test_compiled_manual_backward_gives_the_eager_numbers(eager_rng):
    """agent.compile on top of agent.backward=manual compiles the written-out update."""
    kw = dict(sac_loss="fast", backward="manual", fused_optimizer=False)
    eager = _run(*_agent_and_batch(**kw))
    compiled = _run(*_agent_and_batch(compile=True, **kw))
    _compare(compiled, eager, 1e-4, step_rtol=1e-3)


# ---------------------------------------------------------------------- the discriminators
@pytest.mark.parametrize("gp_weight", [10.0, 0.0])
@pytest.mark.parametrize("kind", ["airl_state", "airl_state_action", "airl_normalised_absorbing",
                                  "airl_relu", "dac"])
def test_manual_discriminator_gradients_are_autograds(kind, gp_weight, fast_actor):
    """BCE (with DAC-style expert weights) + gradient penalty: losses and every parameter's
    gradient as autograd's through the closed-form penalty."""

    loss, absorbing = _discriminator_loss(kind, fast_actor, gp_weight)
    batch = _disc_batch(3, 1, absorbing=absorbing)
    batch["expert", "weight"] = torch.rand(16, 1) + 0.5
    params = list(loss.discriminator.parameters())
    torch.manual_seed(4)  # the penalty's interpolation
    ref = loss(batch.clone())
    (ref["loss_discriminator"] + ref["loss_gradient_penalty"]).backward()
    ref_grads = [p.grad.clone() for p in params]
    for p in params:
        p.grad = None
    torch.manual_seed(4)
    out = loss.forward_backward(batch.clone())
    for k in ref.keys():
        assert torch.allclose(out[k], ref[k], rtol=1e-5, atol=1e-6), (k, out[k], ref[k])
    if gp_weight:
        assert ref["loss_gradient_penalty"] > 0.1
    for p, g in zip(params, ref_grads):
        assert p.grad is not None and p.grad.shape == g.shape
        assert torch.allclose(p.grad, g, rtol=1e-4, atol=1e-6), (p.shape, (p.grad - g).abs().max())


def test_discriminator_update_with_manual_backward(fast_actor):
    """DiscriminatorUpdate with backward='manual' steps on the written-out gradients (the same
    step as autograd's); a D without the closed form warns and keeps autograd."""
    from airl_torchrl.imitation import DiscriminatorUpdate
    from airl_torchrl.modules import AIRLDiscriminator
    from airl_torchrl.objectives import AIRLLoss
    from airl_torchrl.trainer import make_replay_buffer

    batch = _disc_batch(3, 1)
    steps = {}
    for backward in ("autograd", "manual"):
        loss, _ = _discriminator_loss("airl_state", fast_actor)
        expert, policy = make_replay_buffer(100, 16), make_replay_buffer(100, 16)
        expert.extend(batch["expert"])
        policy.extend(batch["policy"])
        opt = torch.optim.Adam(loss.discriminator.parameters(), lr=1e-3)
        update = DiscriminatorUpdate(loss, opt, expert, policy, 16, backward=backward)
        p0 = torch.cat([p.detach().reshape(-1) for p in loss.discriminator.parameters()])
        torch.manual_seed(7)
        for _ in range(3):
            update()
        steps[backward] = torch.cat([p.detach().reshape(-1) for p in
                                     loss.discriminator.parameters()]) - p0
    assert steps["autograd"].norm() > 0
    assert (steps["manual"] - steps["autograd"]).norm() <= 1e-4 * steps["autograd"].norm()
    elu = AIRLLoss(AIRLDiscriminator(3, 1, 0.9, hidden=(8,), activation="elu"),
                   fast_actor.policy_eval, action_low=-2.0, action_high=2.0)
    with pytest.warns(UserWarning, match="uses autograd"):
        update = DiscriminatorUpdate(elu, torch.optim.Adam(elu.discriminator.parameters()),
                                     expert, policy, 16, backward="manual")
    assert update._forward_backward == update._forward_backward_eager
    with pytest.raises(ValueError, match="Tanh or ReLU"):
        elu.forward_backward(batch)


def test_tanh_by_sigmoid_is_tanh_to_float_rounding():
    """D's written-out pass computes tanh as 2 sigmoid(2x) - 1 (faster on some CPUs): within
    2e-7 of tanh everywhere, exactly +-1 far out, odd."""
    from airl_torchrl.modules.networks import PENALTY_TANH, tanh_by_sigmoid

    assert PENALTY_TANH is tanh_by_sigmoid
    x = torch.cat([torch.linspace(-30, 30, 100001), torch.tensor([0.0, 1e-8, -1e-8, 1e-3])])
    ref = torch.tanh(x.double())
    assert float((tanh_by_sigmoid(x).double() - ref).abs().max()) < 2e-7
    assert tanh_by_sigmoid(torch.tensor([-30.0, 30.0])).tolist() == [-1.0, 1.0]
