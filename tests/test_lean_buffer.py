"""LeanReplayBuffer (``trainer.buffer=lean``) leaves the buffer as TorchRL's own add and sample
do: the same storage, writer / storage / sampler state, draws and batches; refusals go through
TorchRL. No timing here: timing is the benchmark's job (docs/performance.md)."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.transforms import Transform

from airl_torchrl.data.lean_buffer import LeanReplayBuffer
from airl_torchrl.trainer import TrainerConfig, make_replay_buffer
from airl_torchrl.transforms.learned_reward import LearnedReward


def _transition(i):
    g = torch.Generator().manual_seed(i)
    return TensorDict({"observation": torch.randn(3, generator=g), "action": torch.rand(2, generator=g),
                       "next": TensorDict({"observation": torch.randn(3, generator=g),
                                           "reward": torch.randn(1, generator=g),
                                           "done": torch.tensor([i % 4 == 0])}, [])}, [])


def _pair(size=7, batch=5, seed=None):
    """TorchRL's buffer and ours, each with its own generator seeded ``seed`` (if given)."""
    gen = lambda: None if seed is None else torch.Generator().manual_seed(seed)  # noqa: E731
    return (TensorDictReplayBuffer(storage=LazyTensorStorage(size), batch_size=batch, generator=gen()),
            LeanReplayBuffer(storage=LazyTensorStorage(size), batch_size=batch, generator=gen()))


def _state(rb):
    st, w = rb.storage, rb._writer
    return dict(cursor=w._cursor, write_count=w._write_count, len=len(rb), last=st._last_cursor,
                revision=int(st._mutation_revision), calls=rb._sample_call_count_value,
                items=rb._sampled_item_count_value)


def _assert_same(a, b):
    assert _state(a) == _state(b)
    sa, sb = a.storage._storage, b.storage._storage
    assert set(sa.keys(True, True)) == set(sb.keys(True, True))
    for k in sa.keys(True, True):
        assert torch.equal(sa[: len(a)][k], sb[: len(b)][k]), k


def _fill(a, b, n=17, start=0):
    for i in range(start, start + n):
        t = _transition(i)
        mine = t.clone()
        assert a.add(t.clone()) == b.add(mine)
        assert set(mine.keys(True, True)) == set(t.keys(True, True))  # the caller's is untouched
        assert (mine == t).all()


def test_add_and_sample_leave_the_buffer_as_torchrls_do():
    a, b = _pair()
    _fill(a, b)  # 17 into 7: the ring wraps twice
    assert b.lean_reason() is None
    _assert_same(a, b)
    assert a.storage._storage["index"][:7].tolist() == list(range(7))
    for seed in range(3):
        torch.manual_seed(seed)
        sa = a.sample()
        ra = torch.rand(1)  # the global stream after the draw
        torch.manual_seed(seed)
        sb = b.sample()
        rb_ = torch.rand(1)
        assert set(sa.keys(True, True)) == set(sb.keys(True, True))
        assert (sa == sb).all() and torch.equal(ra, rb_) and sa.device == sb.device
        assert sb["index"].dtype == torch.int64 and sb.batch_size == torch.Size([5])
    _assert_same(a, b)  # the sample counters too
    assert torch.equal(b.read(torch.tensor([4, 0, 4])).get("index"), torch.tensor([4, 0, 4]))
    idx = torch.tensor([4, 0, 6, -1])
    assert (b.read(idx) == a.storage[idx]).all() and b.read(idx).device == a.storage[idx].device
    # a stored row added again: TorchRL overwrites its index
    again = a.storage[torch.tensor([2])][0].clone()  # with its index entry
    assert a.add(again.clone()) == b.add(again.clone())
    _assert_same(a, b)


def test_read_indexes_the_rows_written_so_far():
    a, b = _pair(size=7)
    _fill(a, b, n=3)
    idx = torch.tensor([-1, 0])  # the last written row, as TorchRL's storage[idx]
    assert (b.read(idx) == a.storage[idx]).all()
    assert b.read(idx).get("index").tolist() == [2, 0]
    with pytest.raises(IndexError):
        a.storage[torch.tensor([4])]  # beyond the rows written
    with pytest.raises(IndexError):
        b.read(torch.tensor([4]))


def _torchrl_paths_fail_for(monkeypatch, rb):
    """TorchRL's add, sample and storage read raise for ``rb`` from now on: what still works
    on it is the lean path."""
    for cls, name in ((TensorDictReplayBuffer, "add"), (TensorDictReplayBuffer, "_sample"),
                      (LazyTensorStorage, "get")):
        original = getattr(cls, name)

        def guarded(self, *args, _original=original, **kwargs):
            if self is rb or self is rb.storage:
                raise AssertionError("TorchRL's path")
            return _original(self, *args, **kwargs)

        monkeypatch.setattr(cls, name, guarded)


def test_the_lean_path_is_taken(monkeypatch):
    """With TorchRL's add and sample made to fail after the first add, the lean ones still run."""
    a, b = _pair()
    _fill(a, b, n=1)

    def fail(*args, **kwargs):
        raise AssertionError("TorchRL's path")

    monkeypatch.setattr(TensorDictReplayBuffer, "add", fail)
    monkeypatch.setattr(TensorDictReplayBuffer, "_sample", fail)
    monkeypatch.setattr(LazyTensorStorage, "get", fail)
    for i in range(1, 9):
        b.add(_transition(i))
    b.sample()
    b.read(torch.tensor([0, 3]))
    with pytest.raises(AssertionError, match="TorchRL's path"):
        a.add(_transition(1))


def test_the_storages_generator_and_the_relabeling_transform(monkeypatch):
    """The storage's own generator draws the batch; an appended transform without an inverse
    (the AIRL buffer's LearnedReward) relabels it, as TorchRL's sample does."""
    a, b = _pair(seed=3)
    assert b.storage._rng is not None
    _fill(a, b)
    reward = lambda td: td["observation"].sum(-1, keepdim=True) * 2  # noqa: E731
    for rb in (a, b):
        rb.append_transform(LearnedReward(reward))
    assert b.lean_reason() is None
    _torchrl_paths_fail_for(monkeypatch, b)
    torch.manual_seed(0)  # the global stream must not matter: the storage's generator draws
    sa = a.sample()
    torch.manual_seed(1)
    sb = b.sample()
    assert (sa == sb).all()
    assert torch.allclose(sb["next", "reward"], 2 * sb["observation"].sum(-1, keepdim=True))
    _fill(a, b, n=3, start=17)  # adds with the transform appended stay lean and equal
    _assert_same(a, b)


class AddOneToAction(Transform):
    def __init__(self):
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=["action"], out_keys_inv=["action"])

    def _inv_apply_transform(self, action):
        return action + 1


def test_a_transform_with_an_inverse_goes_through_torchrl():
    a, b = _pair()
    _fill(a, b, n=2)
    for rb in (a, b):
        rb.append_transform(AddOneToAction())
    assert "inverse" in b.lean_reason()
    checks = []
    reason = b.lean_reason
    b.lean_reason = lambda: checks.append(1) or reason()
    _fill(a, b, n=5, start=2)
    assert len(checks) == 1  # a write through TorchRL cannot lift this refusal: checked once
    _assert_same(a, b)  # the inverse was applied on both
    assert torch.equal(b.storage._storage["action"][3], _transition(3)["action"] + 1)


def test_refusals_name_the_reason():
    b = LeanReplayBuffer(storage=LazyTensorStorage(5), batch_size=2)
    assert "not initialized" in b.lean_reason()
    assert b.add(_transition(0)) == 0 and b.lean_reason() is None  # lifted by the first write
    assert b.add(_transition(1)) == 1 and b._lean_leaves is not None  # and the plan is made
    from torchrl.data import LazyMemmapStorage, SamplerWithoutReplacement
    other = LeanReplayBuffer(storage=LazyTensorStorage(5), batch_size=2,
                             sampler=SamplerWithoutReplacement())
    other.add(_transition(0))
    assert "SamplerWithoutReplacement" in other.lean_reason()
    memmap = LeanReplayBuffer(storage=LazyMemmapStorage(5), batch_size=2)
    memmap.add(_transition(0))
    assert "LazyMemmapStorage" in memmap.lean_reason()


def test_a_transition_with_other_keys_goes_through_torchrl(monkeypatch):
    """TorchRL's add writes what it has and adds new keys: the lean buffer hands it over, then
    plans again with the new key."""
    a, b = _pair()
    _fill(a, b, n=9)  # the ring wrapped: every row written
    missing = _transition(9).exclude("action")  # row 2 keeps its old action, in both
    extra = _transition(10)
    extra["other"] = torch.ones(1)
    for t in (missing, extra):
        assert a.add(t.clone()) == b.add(t.clone())
    assert "other" in b.storage._storage.keys()
    _torchrl_paths_fail_for(monkeypatch, b)
    for i in range(11, 18):  # with the new key, by leaf: every row written again
        t = _transition(i)
        t["other"] = torch.full((1,), float(i))
        assert a.add(t.clone()) == b.add(t.clone())
    _assert_same(a, b)


@pytest.mark.parametrize("how", ["dumps", "state_dict"])
def test_a_loaded_buffer_keeps_writing_into_its_storage(tmp_path, how):
    a, b = _pair()
    _fill(a, b, n=9)
    a2, b2 = _pair()
    if how == "dumps":
        a.dumps(tmp_path / "a")
        b.dumps(tmp_path / "b")
        a2.loads(tmp_path / "a")
        b2.loads(tmp_path / "b")
    else:
        a2.add(_transition(99))
        b2.add(_transition(99))  # a plan made before loading
        a2.load_state_dict(a.state_dict())
        b2.load_state_dict(b.state_dict())
    _assert_same(a2, b2)
    _fill(a2, b2, n=6, start=9)
    _assert_same(a2, b2)
    torch.manual_seed(0)
    sa = a2.sample()
    torch.manual_seed(0)
    assert (sa == b2.sample()).all()


def test_extend_and_empty_between_lean_adds():
    a, b = _pair()
    _fill(a, b, n=3)
    batch = torch.stack([_transition(i) for i in range(10, 14)])
    a.extend(batch.clone())
    b.extend(batch.clone())
    _fill(a, b, n=3, start=20)
    _assert_same(a, b)
    a.empty()
    b.empty()
    _fill(a, b, n=4, start=30)
    _assert_same(a, b)


def test_the_trainer_option_picks_the_buffer():
    assert type(make_replay_buffer(10, 2)) is TensorDictReplayBuffer
    assert type(make_replay_buffer(10, 2, kind="lean")) is LeanReplayBuffer
    with pytest.raises(ValueError, match="buffer must be one of"):
        make_replay_buffer(10, 2, kind="fast")
    with pytest.raises(ValueError, match="buffer must be one of"):
        TrainerConfig(buffer="fast")


@pytest.mark.parametrize("recipe", ["experts", "off_policy_airl", "dac"])
def test_a_run_with_the_lean_buffer_is_the_torchrl_buffers_run(tmp_path, recipe):
    """The same transitions, batches and updates, to the bit (SAC; AIRL and DAC with D's expert
    batch sampled and its policy batch read by leaf, and the generator's batch relabeled)."""
    from airl_torchrl.cli import compose
    from airl_torchrl.experiment import build_rl_run
    from airl_torchrl.imitation import build_imitation_run

    def run(buffer):
        common = [f"trainer.buffer={buffer}", "trainer.total_steps=140", "trainer.warmup_steps=100",
                  "trainer.batch_size=16", "trainer.eval_every=140", "trainer.eval_episodes=1",
                  "trainer.progress=false", "trainer.save_buffer=false", "logger.wandb=false",
                  "agent.hidden=[16,16]"]
        if recipe == "experts":
            cfg = compose("experts", ["env.id=Pendulum-v1", *common])
            trainer = build_rl_run(cfg, 0, tmp_path / buffer)
            trainer.cfg.total_steps = 120  # TorchRL's add initializes the storage, then lean
            trainer.train()
            trainer.cfg.total_steps = 140
        else:
            cfg = compose(recipe, ["env.id=PointMazeLeft-v0", *common, "trainer.schedule=step",
                                   "discriminator.batch_size=16",
                                   "discriminator.hidden=[8,8]", "demos.n_trajectories=2"])
            trainer = build_imitation_run(cfg, 0, tmp_path / buffer)
            trainer.cfg.total_steps = 120
            trainer.train()
            trainer.cfg.total_steps = 140
        if buffer == "lean":  # the rest of the run (D's policy batch, the relabeled batches) by leaf
            with pytest.MonkeyPatch.context() as mp:
                _torchrl_paths_fail_for(mp, trainer.replay_buffer)
                if recipe != "experts":  # D's expert batch too
                    _torchrl_paths_fail_for(mp, trainer.phases[0][1].expert_buffer)
                trainer.train()
        else:
            trainer.train()
        return trainer

    lean, plain = run("lean"), run("torchrl")
    assert type(lean.replay_buffer) is LeanReplayBuffer and lean.replay_buffer.lean_reason() is None
    assert type(plain.replay_buffer) is TensorDictReplayBuffer
    _assert_same(plain.replay_buffer, lean.replay_buffer)
    modules = [lean.agent.loss, plain.agent.loss]
    if recipe != "experts":  # the expert buffers: the same kind as the generator's
        assert lean.phases[0][1].updates == plain.phases[0][1].updates > 0
        modules += [lean.reward_loss, plain.reward_loss]
        assert type(lean.phases[0][1].expert_buffer) is LeanReplayBuffer
        assert type(plain.phases[0][1].expert_buffer) is TensorDictReplayBuffer
    for m_lean, m_plain in zip(modules[::2], modules[1::2]):
        for x, y in zip(m_lean.parameters(), m_plain.parameters()):
            assert torch.equal(x, y)


def test_a_transform_swapped_in_place_is_seen():
    a, b = _pair()
    _fill(a, b, n=2)
    for rb in (a, b):
        rb.append_transform(LearnedReward(lambda td: td["observation"][..., :1]))
    _fill(a, b, n=2, start=2)  # planned with the relabeling
    for rb in (a, b):
        rb._transform.transforms[0] = AddOneToAction()
    assert "inverse" in b.lean_reason()
    _fill(a, b, n=3, start=4)
    _assert_same(a, b)
    assert torch.equal(b.storage._storage["action"][5], _transition(5)["action"] + 1)


def test_a_key_added_through_torchrl_is_sampled():
    a, b = _pair()
    _fill(a, b, n=3)
    batch = torch.stack([_transition(i) for i in range(10, 12)])
    batch["other"] = torch.ones(2, 1)
    for rb in (a, b):
        rb.extend(batch.clone())  # the storage gains "other"
    torch.manual_seed(0)
    sa = a.sample()
    torch.manual_seed(0)
    sb = b.sample()
    assert "other" in sb.keys() and (sa == sb).all()
    t = _transition(20)
    t["other"] = torch.zeros(1)
    assert a.add(t.clone()) == b.add(t.clone())
    _assert_same(a, b)


def test_entries_that_are_not_tensors_go_through_torchrl():
    from tensordict import NonTensorData

    a, b = _pair()
    for i in range(3):
        t = _transition(i)
        t["name"] = NonTensorData(f"s{i}")
        a.add(t.clone())
        b.add(t.clone())
    assert "not tensors" in b.lean_reason()
    torch.manual_seed(0)
    names_a = a.sample()["name"]
    torch.manual_seed(0)
    assert b.sample()["name"] == names_a


def test_delayed_init_goes_through_torchrl_first(monkeypatch):
    a = TensorDictReplayBuffer(storage=LazyTensorStorage(7), batch_size=5, delayed_init=True)
    b = LeanReplayBuffer(storage=LazyTensorStorage(7), batch_size=5, delayed_init=True)
    _fill(a, b, n=1)
    _torchrl_paths_fail_for(monkeypatch, b)
    _fill(a, b, n=8, start=1)
    assert b.lean_reason() is None
    _assert_same(a, b)


def test_a_copy_writes_into_its_own_storage():
    import copy

    a, b = _pair()
    _fill(a, b, n=4)
    b.sample()  # planned
    a.sample()
    a2, b2 = copy.deepcopy(a), copy.deepcopy(b)
    _fill(a2, b2, n=5, start=4)
    _assert_same(a2, b2)
    _assert_same(a, b)  # the originals untouched
    assert b2.storage._storage.get("observation").data_ptr() != b.storage._storage.get("observation").data_ptr()


def test_item_assignment_adding_a_key_is_seen():
    a, b = _pair()
    _fill(a, b, n=3)
    b.sample()
    row = _transition(50)
    row["other"] = torch.ones(1)
    a[1] = row.clone()
    b[1] = row.clone()
    torch.manual_seed(0)
    sa = a.sample()
    torch.manual_seed(0)
    sb = b.sample()
    assert "other" in sb.keys() and (sa == sb).all()


def test_a_shared_buffer_or_storage_goes_through_torchrl():
    b = LeanReplayBuffer(storage=LazyTensorStorage(5), batch_size=2, shared=True)
    b.add(_transition(0))
    assert "shared" in b.lean_reason()
    c = LeanReplayBuffer(storage=LazyTensorStorage(5), batch_size=2)
    c.add(_transition(0))
    c.add(_transition(1))
    assert c._lean()
    c.storage._storage.lock_()  # locked after the plan: seen on the next call
    assert not c._lean() and "locked" in c.lean_reason()


def test_a_refusal_that_a_write_lifts_is_checked_again(monkeypatch):
    """An empty nested TensorDict is refused until extend fills it; then the lean path runs."""
    def with_info(i, filled):
        t = _transition(i)
        t["info"] = TensorDict({"x": torch.ones(1) * i} if filled else {}, [])
        return t

    a, b = _pair()
    for i in range(2):
        a.add(with_info(i, False))
        b.add(with_info(i, False))
    assert "empty nested" in b.lean_reason() and not b._lean()
    batch = torch.stack([with_info(i, True) for i in range(2, 4)])
    a.extend(batch.clone())
    b.extend(batch.clone())
    assert b.lean_reason() is None
    _torchrl_paths_fail_for(monkeypatch, b)
    for i in range(4, 9):
        t = with_info(i, True)
        assert a.add(t.clone()) == b.add(t.clone())
    _assert_same(a, b)


def test_a_transition_missing_a_key_keeps_the_plan():
    a, b = _pair()
    _fill(a, b, n=3)
    assert b._lean()
    plan = b._lean_leaves
    t = _transition(3).exclude("action")
    assert a.add(t.clone()) == b.add(t.clone())  # through TorchRL: no key added
    assert b._lean_leaves is plan and b._lean()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a GPU")
def test_a_lean_sample_on_a_gpu_is_torchrls_draw(monkeypatch):
    a = TensorDictReplayBuffer(storage=LazyTensorStorage(100, device="cuda"), batch_size=8)
    b = LeanReplayBuffer(storage=LazyTensorStorage(100, device="cuda"), batch_size=8)
    for rb in (a, b):
        rb.extend(TensorDict({"x": torch.arange(100.0)}, [100]))
    assert b.lean_reason() is None
    _torchrl_paths_fail_for(monkeypatch, b)  # what still samples b is the lean path
    torch.manual_seed(0)
    mine = b.sample()
    torch.manual_seed(0)
    theirs = a.sample()
    assert mine["x"].device.type == "cuda"
    assert torch.equal(mine["x"], theirs["x"]) and torch.equal(mine["index"], theirs["index"])
