"""The compiled update's Adam step and divergence guard (airl_torchrl.optim): torch.optim.Adam's
numbers, and nothing applied when anything is not finite."""
import copy

import pytest
import torch

from airl_torchrl.guard import DivergenceError
from airl_torchrl.optim import adam_inputs, check_guardable, guarded_adam_step, guarded_lerp_
from tests.test_speedups import (  # noqa: F401  (eager_rng, fast_actor: fixtures)
    _agent_and_batch,
    _discriminator_loss,
    _disc_batch,
    eager_rng,
    fast_actor,
)


def _net_and_grads(seed=0):
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.Tanh(), torch.nn.Linear(8, 2))
    return net, [torch.randn(4, 4) for _ in range(4)]


def _set_grads(net, x):
    net.zero_grad(set_to_none=True)
    net(x).pow(2).sum().backward()


def _state(opt):
    return [t.clone() for p in opt.param_groups[0]["params"]
            for t in (p.detach(), *(opt.state[p][k] for k in ("step", "exp_avg", "exp_avg_sq")))]


@pytest.mark.parametrize("fused", [False, True])
def test_guarded_adam_step_is_torchs_adam(fused):
    net, xs = _net_and_grads()
    twin = copy.deepcopy(net)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3, betas=(0.8, 0.95), eps=1e-6, fused=fused or None)
    ref = torch.optim.Adam(twin.parameters(), lr=3e-3, betas=(0.8, 0.95), eps=1e-6, fused=fused or None)
    check_guardable(opt)
    for i, x in enumerate(xs):
        if i == 2:  # a scheduled learning rate
            for o in (opt, ref):
                o.param_groups[0]["lr"] = 1e-2
        _set_grads(net, x)
        _set_grads(twin, x)
        ok = guarded_adam_step(*adam_inputs([opt]), [torch.tensor(1.0)])
        ref.step()
        assert bool(ok)
    for a, b in zip(_state(opt), _state(ref)):
        assert torch.allclose(a, b, rtol=1e-6, atol=1e-7)
    assert not torch.equal(net[0].weight, _net_and_grads()[0][0].weight)  # it did step


@pytest.mark.parametrize("bad", ["loss", "grad", "new_parameter"])
def test_guarded_adam_step_applies_nothing_when_anything_is_not_finite(bad):
    net, xs = _net_and_grads()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    _set_grads(net, xs[0])
    guarded_adam_step(*adam_inputs([opt]), [torch.tensor(0.5)])  # one good step first
    before = _state(opt)
    _set_grads(net, xs[1])
    groups, lrs = adam_inputs([opt])
    checked = [torch.tensor(0.5)]
    if bad == "loss":
        checked = [torch.tensor(float("nan"))]
    elif bad == "grad":
        net[2].bias.grad[0] = float("inf")
    else:
        lrs = [torch.tensor(float("inf"))]
    ok = guarded_adam_step(groups, lrs, checked)
    assert not bool(ok)
    for a, b in zip(_state(opt), before):
        assert torch.equal(a, b)


def test_guarded_lerp_moves_targets_only_when_ok():
    targets, sources = [torch.zeros(3), torch.ones(2)], [torch.ones(3), torch.full((2,), 3.0)]
    guarded_lerp_(targets, sources, 0.25, torch.tensor(False))
    assert torch.equal(targets[0], torch.zeros(3)) and torch.equal(targets[1], torch.ones(2))
    guarded_lerp_(targets, sources, 0.25, torch.tensor(True))
    assert torch.allclose(targets[0], torch.full((3,), 0.25))
    assert torch.allclose(targets[1], torch.full((2,), 1.5))


def test_only_plain_single_group_adam_is_guardable():
    params = [torch.nn.Parameter(torch.zeros(2))]
    with pytest.raises(ValueError, match="torch.optim.Adam"):
        check_guardable(torch.optim.SGD(params, lr=0.1))
    with pytest.raises(ValueError, match="weight_decay"):
        check_guardable(torch.optim.Adam(params, weight_decay=1e-2))
    with pytest.raises(ValueError, match="one parameter group"):
        check_guardable(torch.optim.Adam([{"params": params}, {"params": [torch.nn.Parameter(torch.ones(1))]}]))


def _everything(agent):
    """Parameters, targets and Adam's state of an agent, as one list."""
    out = [t.detach().clone() for t in agent.loss.state_dict().values()]
    for g in agent.groups:
        out += [t.clone() for s in g.optimizer.state.values() for t in s.values()]
    return out


def test_compiled_agent_update_matches_eager_and_refuses_a_non_finite_batch(eager_rng):
    kw = dict(sac_loss="fast", backward="manual", fused_optimizer=True)
    eager, batches = _agent_and_batch(**kw)
    compiled, _ = _agent_and_batch(compile=True, **kw)
    assert compiled._guarded_update is not None and eager._guarded_update is None
    for b in batches:
        torch.manual_seed(3)
        eager.update(b.clone())
        torch.manual_seed(3)
        compiled.update(b.clone())
    for a, b in zip(_everything(compiled), _everything(eager)):  # targets and Adam state too
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-5)
    before = _everything(compiled)
    bad = batches[0].clone()
    bad["observation"][3, 0] = float("inf")
    with pytest.raises(DivergenceError, match="non-finite loss_(actor|qvalue) in FastSACLoss at update 3"):
        compiled.update(bad)
    for a, b in zip(_everything(compiled), before):  # nothing applied
        assert torch.equal(a, b)
    assert compiled.num_updates == 3


def test_compiled_update_does_not_recompile_under_lr_and_entropy_schedules(eager_rng):
    """The learning rate enters the graph as a tensor and the target entropy as a buffer: a
    schedule changes numbers, not the graph."""
    import torch._dynamo.config as dynamo_config

    agent, batches = _agent_and_batch(sac_loss="fast", backward="manual", compile=True,
                                      lr_final=1e-5, lr_anneal=(1, 6),
                                      target_entropy_final=-3.0, target_entropy_anneal=(1, 6))
    agent.update(batches[0].clone())  # compiles
    lrs = []
    with dynamo_config.patch(error_on_recompile=True):
        for i in range(5):
            agent.update(batches[i % 3].clone())
            lrs.append(agent.groups[0].optimizer.param_groups[0]["lr"])
    assert len(set(lrs)) == 5 and min(lrs) < 1e-4  # the schedule did move


def test_compiled_discriminator_update_refuses_a_non_finite_batch(eager_rng, fast_actor):
    """D's compiled graph with the written-out gradients takes Adam's step behind the guard: an
    inf observation names D's loss, and D and its optimizer are left as they were."""
    from airl_torchrl.imitation import DiscriminatorUpdate

    class Source:  # DiscriminatorUpdate's two buffers: good batches, then one with an inf
        def __init__(self, side):
            self.side, self.bad, self.storage = side, False, self

        def sample(self, n):
            half = _disc_batch(3, 1, n, seed=1)[self.side]
            if self.bad:
                half["observation"][0, 0] = float("inf")
            return half

        def __getitem__(self, idx):
            return self.sample(len(idx))

        def __len__(self):
            return 100

    loss, _ = _discriminator_loss("airl_state", fast_actor)
    optimizer = torch.optim.Adam(loss.discriminator.parameters(), lr=1e-2)
    expert, policy = Source("expert"), Source("policy")
    update = DiscriminatorUpdate(loss, optimizer, expert, policy, 16, compile=True, backward="manual")
    assert update._guarded_step is not None
    update()
    update()
    state = lambda: [t.clone() for t in loss.discriminator.state_dict().values()] + [  # noqa: E731
        t.clone() for s in optimizer.state.values() for t in s.values()]
    before = state()
    expert.bad = True
    with pytest.raises(DivergenceError, match="non-finite loss_discriminator in AIRLLoss at update 2"):
        update()
    assert all(torch.equal(a, b) for a, b in zip(state(), before))
    assert update.steps_taken == 2
