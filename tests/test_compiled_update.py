"""Compiled updates keep the divergence guard: a non-finite batch is named and nothing is
applied, and schedules do not recompile the graph."""
import pytest
import torch

from airl_torchrl.guard import DivergenceError
from tests.test_speedups import (  # noqa: F401  (eager_rng, fast_actor: fixtures)
    _agent_and_batch,
    _discriminator_loss,
    _disc_batch,
    eager_rng,
    fast_actor,
)


def _everything(agent):
    """Parameters, targets and Adam's state of an agent, as one list."""
    out = [t.detach().clone() for t in agent.loss.state_dict().values()]
    for g in agent.groups:
        out += [t.clone() for s in g.optimizer.state.values() for t in s.values()]
    return out


def test_compiled_agent_update_matches_eager_and_refuses_a_non_finite_batch(eager_rng):
    kw = dict(sac_loss="fast", fused_optimizer=True)
    eager, batches = _agent_and_batch(**kw)
    compiled, _ = _agent_and_batch(compile=True, **kw)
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
    """The target entropy is a buffer and the learning rate lives outside the graph (in the
    optimizer): a schedule changes numbers, not the graph."""
    import torch._dynamo.config as dynamo_config

    agent, batches = _agent_and_batch(sac_loss="fast", compile=True,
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
    """An inf observation in D's compiled update names D's loss, and D and its optimizer are
    left as they were."""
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
    update = DiscriminatorUpdate(loss, optimizer, expert, policy, 16, compile=True)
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
