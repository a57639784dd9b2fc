"""AIRL and DAC discriminator losses against hand computations of eqs. 3.1-3.5."""
import math

import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict

from airl_torchrl import make_env
from airl_torchrl.agents import AgentConfig, make_agent
from airl_torchrl.discriminator import DiscriminatorConfig
from airl_torchrl.modules import AIRLDiscriminator, DACDiscriminator
from airl_torchrl.objectives import IMPLEMENTATIONS, AIRLLoss, DACLoss

GAMMA = 0.9


def linear_airl(reward_input="state", absorbing=False):
    """g(s[,a]) and h(s) linear with set weights (hidden=() -> one Linear layer)."""
    d = AIRLDiscriminator(3, 2, GAMMA, reward_input=reward_input, hidden=(), absorbing=absorbing)
    with torch.no_grad():
        g_w = [1.0, 2.0, -1.0] + ([0.5, -0.5] if reward_input == "state_action" else [])
        d.g_net[0].weight.copy_(torch.tensor([g_w]))
        d.g_net[0].bias.fill_(0.5)
        d.h_net[0].weight.copy_(torch.tensor([[0.5, -1.0, 0.0]]))
        d.h_net[0].bias.fill_(0.1)
    return d


def g_hand(s, a=None):
    out = 1.0 * s[0] + 2.0 * s[1] - 1.0 * s[2] + 0.5
    if a is not None:
        out += 0.5 * a[0] - 0.5 * a[1]
    return out


def h_hand(s):
    return 0.5 * s[0] - 1.0 * s[1] + 0.1


def transitions(obs, act, next_obs, terminated):
    n = len(obs)
    return TensorDict({"observation": torch.tensor(obs), "action": torch.tensor(act),
                       ("next", "observation"): torch.tensor(next_obs),
                       ("next", "terminated"): torch.tensor(terminated).reshape(n, 1)}, [n])


S = [[0.1, 0.2, 0.3], [-0.5, 0.4, 1.0]]
A = [[0.3, -0.2], [0.9, 0.5]]
S2 = [[0.2, 0.1, -0.3], [0.0, 1.0, 2.0]]


@pytest.fixture(scope="module")
def actor():
    torch.manual_seed(0)
    env = make_env("PointMazeLeft-v0")
    return make_agent(env, AgentConfig(hidden=(8,))).policy_eval


@pytest.mark.parametrize("reward_input", ["state", "state_action"])
def test_f_matches_eq_3_3_and_terminal_does_not_bootstrap(reward_input):
    d = linear_airl(reward_input)
    td = transitions(S, A, S2, [False, True])
    f = d.f(td["observation"], td["action"], td["next", "observation"], td["next", "terminated"])
    for i in range(2):
        a = A[i] if reward_input == "state_action" else None
        bootstrap = 0.0 if i == 1 else GAMMA * h_hand(S2[i])
        expected = g_hand(S[i], a) + bootstrap - h_hand(S[i])
        assert f[i].item() == pytest.approx(expected, abs=1e-6)


def hand_log_pi(actor, obs, act):
    """log of a tanh-squashed Gaussian: log N(atanh a; mu, sigma) - sum log(1 - a^2)."""
    td = actor[0](TensorDict({"observation": torch.tensor([obs])}, [1]))  # loc, scale
    loc, scale = td["loc"][0], td["scale"][0]
    total = 0.0
    for j, a in enumerate(act):
        u = math.atanh(a)
        total += torch.distributions.Normal(loc[j], scale[j]).log_prob(torch.tensor(u)).item()
        total -= math.log(1 - a * a)
    return total


def test_logit_is_f_minus_log_pi_with_tanh_correction(actor):
    d = linear_airl()
    loss = AIRLLoss(d, actor)
    td = transitions(S, A, S2, [False, False])
    logits = loss.logits(td)
    for i in range(2):
        f = g_hand(S[i]) + GAMMA * h_hand(S2[i]) - h_hand(S[i])
        assert logits[i].item() == pytest.approx(f - hand_log_pi(actor, S[i], A[i]), abs=1e-4)


def test_bce_labels_expert_one_policy_zero_and_weights(actor):
    d = linear_airl()
    loss = AIRLLoss(d, actor, gp_weight=0.0)
    e = transitions(S, A, S2, [False, False])
    p = transitions(S2, A, S, [False, False])
    e["weight"] = torch.tensor([[1.0], [0.25]])
    out = loss(TensorDict({"expert": e, "policy": p}, []))
    le, lp = loss.logits(e), loss.logits(p)
    sig = torch.sigmoid
    expected = (-(torch.log(sig(le))) * e["weight"]).mean() - torch.log(1 - sig(lp)).mean()
    assert out["loss_discriminator"].item() == pytest.approx(expected.item(), rel=1e-5)
    assert out["loss_gradient_penalty"].item() == 0.0
    assert out["accuracy_expert"].item() == pytest.approx((le > 0).float().mean().item())
    assert out["d_policy"].item() == pytest.approx(sig(lp).mean().item(), rel=1e-5)


def test_behaviour_log_prob_scores_the_policy_half_with_the_stored_density(actor):
    """logit = f - log mu(a|s) for the policy half (mu: the collecting policy, its log-density
    stored in the batch), f - log pi(a|s) under the current pi for the expert half."""
    d = linear_airl()
    loss = AIRLLoss(d, actor, gp_weight=0.0, behaviour_log_prob=True)
    e = transitions(S, A, S2, [False, False])
    p = transitions(S2, A, S, [False, False])
    p["action_log_prob"] = torch.tensor([3.0, -7.0])
    out = loss(TensorDict({"expert": e, "policy": p}, []))
    f = lambda s, s2: g_hand(s) + GAMMA * h_hand(s2) - h_hand(s)  # noqa: E731
    le = [f(S[i], S2[i]) - hand_log_pi(actor, S[i], A[i]) for i in range(2)]
    lp = [f(S2[0], S[0]) - 3.0, f(S2[1], S[1]) + 7.0]
    softplus = lambda x: math.log1p(math.exp(x))  # noqa: E731  -log(1 - D) of a logit x
    expected = sum(softplus(-x) for x in le) / 2 + sum(softplus(x) for x in lp) / 2
    assert out["loss_discriminator"].item() == pytest.approx(expected, rel=1e-5)
    # the stored density is what changes the loss: the current pi gives another value
    current = AIRLLoss(d, actor, gp_weight=0.0)(TensorDict({"expert": e, "policy": p}, []))
    assert abs(current["loss_discriminator"].item() - expected) > 1e-2
    assert ("policy", "action_log_prob") in loss.in_keys
    assert ("policy", "action_log_prob") not in AIRLLoss(d, actor).in_keys
    del p["action_log_prob"]
    with pytest.raises(KeyError, match="action_log_prob"):
        loss(TensorDict({"expert": e, "policy": p}, []))
    p["lp"] = torch.tensor([[1.0, 2.0], [3.0, 4.0]])
    loss.set_keys(log_prob="lp")
    with pytest.raises(ValueError, match="one entry per transition"):
        loss(TensorDict({"expert": e, "policy": p}, []))


def test_confident_correct_discriminator_has_low_loss_and_swapped_high():
    d = DACDiscriminator(3, 2, hidden=())
    with torch.no_grad():  # logit = 10 * s_0: expert s_0 = +1, policy s_0 = -1
        d.net[0].weight.copy_(torch.tensor([[10.0, 0, 0, 0, 0]]))
        d.net[0].bias.zero_()
    e = transitions([[1.0, 0, 0]] * 4, [[0.0, 0.0]] * 4, [[0.0, 0, 0]] * 4, [False] * 4)
    p = transitions([[-1.0, 0, 0]] * 4, [[0.0, 0.0]] * 4, [[0.0, 0, 0]] * 4, [False] * 4)
    loss = DACLoss(d, gp_weight=0.0)
    right = loss(TensorDict({"expert": e, "policy": p}, []))
    wrong = loss(TensorDict({"expert": p, "policy": e}, []))
    assert right["loss_discriminator"] < 1e-3 < 10 < wrong["loss_discriminator"]
    assert right["accuracy_expert"] == 1 and right["accuracy_policy"] == 1


@pytest.mark.parametrize("center", [1.0, 0.0])
@pytest.mark.parametrize("which", ["airl", "dac"])
def test_gradient_penalty_against_hand_computation(which, center, actor):
    # with linear scores the gradient w.r.t. the interpolated input is constant
    if which == "airl":
        d = linear_airl("state_action")
        loss = AIRLLoss(d, actor, gp_weight=10.0, gp_center=center)
        grad_s = torch.tensor([1.0, 2.0, -1.0]) - torch.tensor([0.5, -1.0, 0.0])
        grad_a = torch.tensor([0.5, -0.5])
        grad_s2 = GAMMA * torch.tensor([0.5, -1.0, 0.0])
        norm = torch.cat([grad_s, grad_a, grad_s2]).norm()
    else:
        d = DACDiscriminator(3, 2, hidden=())
        with torch.no_grad():
            d.net[0].weight.copy_(torch.tensor([[1.0, -2.0, 0.5, 3.0, 0.0]]))
        loss = DACLoss(d, gp_weight=10.0, gp_center=center)
        norm = torch.tensor([1.0, -2.0, 0.5, 3.0, 0.0]).norm()
    e = transitions(S, A, S2, [False, False])
    p = transitions(S2, A, S, [False, False])
    out = loss(TensorDict({"expert": e, "policy": p}, []))
    expected = 10 * (norm.item() - center) ** 2  # zero-centred: 10 ||grad||^2
    assert out["loss_gradient_penalty"].item() == pytest.approx(expected, rel=1e-4)


def test_gradient_penalty_pulls_gradient_norm_to_one():
    torch.manual_seed(0)
    d = DACDiscriminator(3, 2, hidden=(16,))
    loss = DACLoss(d, gp_weight=10.0)
    opt = torch.optim.Adam(d.parameters(), lr=1e-2)
    g = torch.Generator().manual_seed(0)
    def batch():
        return transitions(torch.randn(64, 3, generator=g).tolist(), torch.rand(64, 2, generator=g).tolist(),
                           torch.randn(64, 3, generator=g).tolist(), [False] * 64)
    first = None
    for _ in range(200):
        out = loss(TensorDict({"expert": batch(), "policy": batch()}, []))
        first = out["loss_gradient_penalty"].item() if first is None else first
        opt.zero_grad()
        out["loss_gradient_penalty"].backward()
        opt.step()
    assert out["loss_gradient_penalty"].item() < 0.1 * first


def test_expert_actions_on_the_bounds_have_finite_log_pi(actor):
    loss = AIRLLoss(linear_airl(), actor)
    lp = loss.log_pi(torch.zeros(3, 3), torch.tensor([[1.0, -1.0], [1.0, 1.0], [0.0, -1.0]]))
    assert torch.isfinite(lp).all()


def test_absorbing_action_is_masked(actor):
    d = linear_airl("state_action", absorbing=True)
    loss = AIRLLoss(d, actor)
    absorbing = [[0.0, 0.0, 1.0]]
    t1 = transitions(absorbing, [[0.9, -0.9]], absorbing, [False])
    t2 = transitions(absorbing, [[0.0, 0.0]], absorbing, [False])
    torch.testing.assert_close(loss.logits(t1), loss.logits(t2))
    real = [[0.0, 0.0, 0.0]]
    assert not torch.allclose(loss.logits(transitions(real, [[0.9, -0.9]], real, [False])),
                              loss.logits(transitions(real, [[0.0, 0.0]], real, [False])))


def test_behaviour_log_prob_scores_absorbing_policy_rows_as_expert_rows(actor):
    """D reads (s_a, 0) at an absorbing state in either half: under behaviour_log_prob the
    policy half's absorbing rows keep the current pi's log pi(0|s_a), its real rows the stored
    density."""
    d = linear_airl(absorbing=True)
    loss = AIRLLoss(d, actor, gp_weight=0.0, behaviour_log_prob=True)
    rows = [[0.0, 0.0, 1.0], [0.1, 0.2, 0.0]]  # an absorbing state, a real one
    e = transitions(rows, A, rows, [False, False])
    p = transitions(rows, A, rows, [False, False])
    p["action_log_prob"] = torch.tensor([5.0, -7.0])
    out = loss(TensorDict({"expert": e, "policy": p}, []))
    current = loss.logits(p)  # f - log pi under the current pi, action of s_a masked
    log_pi_real = loss.log_pi(torch.tensor([rows[1]]), torch.tensor([A[1]]))[0, 0]
    lp = torch.stack([current[0, 0], current[1, 0] + log_pi_real + 7.0])
    le = loss.logits(e)[:, 0]
    expected = F.softplus(-le).mean() + F.softplus(lp).mean()
    assert out["loss_discriminator"].item() == pytest.approx(expected.item(), rel=1e-5)



def test_behaviour_log_prob_of_a_policy_half_without_absorbing_rows_is_the_stored_density(actor):
    """With absorbing states on but none in the policy half, its log pi is the stored density
    on every row (the eager update then skips the current pi's log pi of that half)."""
    d = linear_airl(absorbing=True)
    loss = AIRLLoss(d, actor, gp_weight=0.0, behaviour_log_prob=True)
    rows = [[0.3, 0.1, 0.0], [0.1, 0.2, 0.0]]
    e = transitions(rows, A, rows, [False, False])
    p = transitions(rows, A, rows, [False, False])
    p["action_log_prob"] = torch.tensor([5.0, -7.0])
    out = loss(TensorDict({"expert": e, "policy": p}, []))
    current = loss.logits(p)[:, 0]  # f - log pi under the current pi
    log_pi = loss.log_pi(torch.tensor(rows), torch.tensor(A))[:, 0]
    lp = current + log_pi - torch.tensor([5.0, -7.0])
    expected = F.softplus(-loss.logits(e)[:, 0]).mean() + F.softplus(lp).mean()
    assert out["loss_discriminator"].item() == pytest.approx(expected.item(), rel=1e-5)

@pytest.mark.parametrize("impl", [1, 2, 3, 4])
def test_generator_reward_variants(impl, actor):
    reward_input, generator_reward = IMPLEMENTATIONS[impl]
    d = linear_airl(reward_input)
    loss = AIRLLoss(d, actor, generator_reward=generator_reward)
    td = transitions(S, A, S2, [False, False])
    r = loss.reward(td)
    for i in range(2):
        a = A[i] if reward_input == "state_action" else None
        if generator_reward == "reward_net":  # r_psi
            expected = g_hand(S[i], a)
        else:  # log D - log(1 - D) = f - log pi
            expected = (g_hand(S[i], a) + GAMMA * h_hand(S2[i]) - h_hand(S[i])
                        - hand_log_pi(actor, S[i], A[i]))
        assert r[i].item() == pytest.approx(expected, abs=1e-4)
    sig = torch.sigmoid(loss.logits(td))
    if generator_reward == "airl":
        torch.testing.assert_close(r, torch.log(sig) - torch.log(1 - sig), rtol=1e-4, atol=1e-4)


def test_dac_reward_is_log_d_minus_log_one_minus_d():
    torch.manual_seed(0)
    loss = DACLoss(DACDiscriminator(3, 2))
    td = transitions(S, A, S2, [False, False])
    sig = torch.sigmoid(loss.logits(td))
    torch.testing.assert_close(loss.reward(td), torch.log(sig) - torch.log(1 - sig), rtol=1e-4, atol=1e-5)


def test_bad_inputs(actor):
    with pytest.raises(ValueError, match="reward_input"):
        AIRLDiscriminator(3, 2, 0.99, reward_input="next_state")
    with pytest.raises(ValueError, match="gamma"):
        AIRLDiscriminator(3, 2, 1.5)
    with pytest.raises(ValueError, match="generator_reward"):
        AIRLLoss(linear_airl(), actor, generator_reward="gail")
    with pytest.raises(ValueError, match="gp_weight"):
        DACLoss(DACDiscriminator(3, 2), gp_weight=-1)
    for make in (lambda: AIRLLoss(linear_airl(), actor, gp_center=0.5),
                 lambda: DACLoss(DACDiscriminator(3, 2), gp_center=0.5),
                 lambda: DiscriminatorConfig(gp_center=0.5)):
        with pytest.raises(ValueError, match="gp_center"):
            make()
    loss = DACLoss(DACDiscriminator(3, 2))
    with pytest.raises(ValueError, match="same size"):
        loss(TensorDict({"expert": transitions(S, A, S2, [False, False]),
                         "policy": transitions(S[:1], A[:1], S2[:1], [False])}, []))


def test_bad_batches_are_refused_with_the_key_or_shape_named(actor):
    loss = AIRLLoss(linear_airl(), actor)
    good = transitions(S, A, S2, [False, True])
    missing = good.clone()
    del missing["next", "terminated"]
    with pytest.raises(KeyError, match="next/terminated.*set_keys\\(terminated="):
        loss(TensorDict({"expert": good, "policy": missing}, []))
    with pytest.raises(KeyError, match="no entry policy"):
        loss(TensorDict({"expert": good}, []))
    narrow = transitions(S, [[0.3], [0.9]], S2, [False, True])  # [B, 1] against 2-D actions
    with pytest.raises(ValueError, match="action must end in 2 features"):
        loss(TensorDict({"expert": good, "policy": narrow}, []))
    with pytest.raises(ValueError, match="action must end in 2 features"):
        DACLoss(DACDiscriminator(3, 2))(TensorDict({"expert": narrow, "policy": narrow}, []))
    with pytest.raises(TypeError, match="float64"):
        loss.reward(good.apply(lambda x: x.double() if x.is_floating_point() else x))
    weighted = TensorDict(good.to_dict(), [])  # unbatched: TensorDict cannot check the weight
    weighted["expert_weight"] = torch.ones(3)
    loss.set_keys(weight="expert_weight")
    with pytest.raises(ValueError, match="one entry per transition"):
        loss(TensorDict({"expert": weighted, "policy": good}, []))


def test_rewards_read_only_what_they_score(actor):
    """r_psi(s) and DAC's D(s, a) score an (s, a) batch; f - log pi needs s' and the flags."""
    sa = transitions(S, A, S2, [False, True]).select("observation", "action")
    loss = AIRLLoss(linear_airl(), actor)
    torch.testing.assert_close(loss.reward(sa), torch.tensor([[g_hand(s)] for s in S]))
    dac = DACLoss(DACDiscriminator(3, 2))
    torch.testing.assert_close(dac.reward(sa), dac.reward(transitions(S, A, S2, [False, True])))
    with pytest.raises(KeyError, match="next/observation"):
        AIRLLoss(linear_airl(), actor, generator_reward="airl").reward(sa)
    # DAC's loss without flags: its D(s, a) reads none
    torch.manual_seed(3)
    out = dac(TensorDict({"expert": sa, "policy": sa.clone()}, []))
    assert torch.isfinite(out["loss_gradient_penalty"])


def test_collector_shaped_batches_and_flat_flags_match_the_flat_batch(actor):
    """A [2, 4] batch is the same 8 transitions as a [8] one; [B] flags and weights are the
    same as [B, 1] ones (not broadcast to [B, B])."""
    torch.manual_seed(1)
    flat = {h: TensorDict({"observation": torch.randn(8, 3), "action": torch.rand(8, 2) * 2 - 1,
                           ("next", "observation"): torch.randn(8, 3),
                           ("next", "terminated"): torch.rand(8, 1) < 0.3}, [8])
            for h in ("expert", "policy")}
    flat["expert"]["weight"] = torch.rand(8, 1) + 0.5
    for loss in (AIRLLoss(linear_airl("state_action"), actor, generator_reward="airl"),
                 DACLoss(DACDiscriminator(3, 2))):
        def value(batch):
            torch.manual_seed(2)  # the penalty's draws
            out = loss(TensorDict(batch, []))
            return torch.stack([out["loss_discriminator"], out["loss_gradient_penalty"]])
        want = value(flat)
        torch.testing.assert_close(value({h: td.reshape(2, 4) for h, td in flat.items()}), want)
        bare = {h: td.clone() for h, td in flat.items()}
        for td in bare.values():
            td["next", "terminated"] = td["next", "terminated"].squeeze(-1)
        bare["expert"]["weight"] = bare["expert"]["weight"].squeeze(-1)
        torch.testing.assert_close(value(bare), want)
        torch.testing.assert_close(loss.reward(bare["policy"]), loss.reward(flat["policy"]))


def test_airl_loss_clamps_inside_the_actors_own_bounds():
    """By default the bounds are the actor's action spec (here [-2, 2]): an action of 1.9 is
    scored as 1.9, not clamped to 1; bounds that disagree with the actor's are refused."""
    from torchrl.data import Bounded, Unbounded
    from airl_torchrl.modules import make_tanh_gaussian_actor
    torch.manual_seed(0)
    wide = make_tanh_gaussian_actor(Unbounded(shape=(3,)), Bounded(low=-2.0, high=2.0, shape=(2,)),
                                    hidden=(8,))
    loss = AIRLLoss(linear_airl(), wide)
    s, a = torch.randn(2, 3), torch.tensor([[1.9, -1.5], [0.5, -1.99]])
    want = wide.get_dist(TensorDict({"observation": s}, [2])).log_prob(a).unsqueeze(-1)
    torch.testing.assert_close(loss.log_pi(s, a), want)
    assert loss.action_max[0] == pytest.approx(2.0 - 4e-4)
    with pytest.raises(ValueError, match="differ from the actor's"):
        AIRLLoss(linear_airl(), wide, action_low=-1.0, action_high=1.0)
    with pytest.raises(ValueError, match="both action_low and action_high"):
        AIRLLoss(linear_airl(), wide, action_low=-2.0)
    AIRLLoss(linear_airl(), wide, action_low=-2.0, action_high=2.0)  # agreeing bounds


def test_normalised_discriminator_f_and_gradient_penalty_by_hand(actor):
    """normalize_obs: g and h read (s - loc) / scale, and the penalty's gradient is taken in
    those coordinates: with linear g and h, d f / d s_norm = (w_g - w_h) / scale * scale."""
    loc, scale = torch.tensor([0.1, -0.2, 0.0]), torch.tensor([0.5, 2.0, 0.25])
    d = linear_airl("state_action")
    n = AIRLDiscriminator(3, 2, GAMMA, reward_input="state_action", hidden=(), normalize_obs=True)
    n.load_state_dict(d.state_dict(), strict=False)  # the weights; loc 0 and scale 1 so far
    n.set_obs_normalization(loc, scale)
    td = transitions(S, A, S2, [False, True])
    norm = lambda x: ((torch.tensor(x) - loc) / scale).tolist()  # noqa: E731
    f = n.f(td["observation"], td["action"], td["next", "observation"], td["next", "terminated"])
    for i in range(2):
        s, s2 = norm(S[i]), norm(S2[i])
        expected = g_hand(s, A[i]) + (0.0 if i == 1 else GAMMA * h_hand(s2)) - h_hand(s)
        assert f[i].item() == pytest.approx(expected, abs=1e-5)
    # the penalty: in normalised coordinates the linear f has the hand gradient of linear_airl
    grad = torch.cat([torch.tensor([1.0, 2.0, -1.0]) - torch.tensor([0.5, -1.0, 0.0]),
                      torch.tensor([0.5, -0.5]), GAMMA * torch.tensor([0.5, -1.0, 0.0])]).norm()
    e, p = transitions(S, A, S2, [False, False]), transitions(S2, A, S, [False, False])
    gp = AIRLLoss(n, actor, gp_weight=10.0)(TensorDict({"expert": e, "policy": p}, []))
    assert gp["loss_gradient_penalty"].item() == pytest.approx(10 * (grad.item() - 1) ** 2, rel=1e-4)
    # raw coordinates would have given another value: the scales matter
    raw = (torch.cat([(torch.tensor([1.0, 2.0, -1.0]) - torch.tensor([0.5, -1.0, 0.0])) / scale,
                      torch.tensor([0.5, -0.5]), GAMMA * torch.tensor([0.5, -1.0, 0.0]) / scale]).norm())
    assert abs(raw - grad) > 0.5
    with pytest.raises(ValueError, match="positive scale"):
        n.set_obs_normalization(loc, torch.zeros(3))
    with pytest.raises(ValueError, match="normalize_obs=False"):
        d.set_obs_normalization(loc, scale)


def test_normalisation_leaves_absorbing_states_and_unbatched_inputs_alone():
    n = AIRLDiscriminator(3, 2, GAMMA, hidden=(4,), absorbing=True, normalize_obs=True)
    n.set_obs_normalization(torch.tensor([1.0, 2.0, 0.0]), torch.tensor([0.5, 0.1, 1.0]))
    obs = torch.tensor([[0.0, 0.0, 1.0], [1.5, 2.1, 0.0]])  # absorbing, then a real state
    assert torch.equal(n._norm(obs)[0], obs[0])  # not pulled to -loc/scale
    assert torch.allclose(n._norm(obs)[1], torch.tensor([1.0, 1.0, 0.0]))
    s_obs, _, s_next = n.input_scales(obs, None, obs.flip(0))
    assert s_obs[0].tolist() == [1.0, 1.0, 1.0] and torch.allclose(s_obs[1], torch.tensor([0.5, 0.1, 1.0]))
    assert s_next[1].tolist() == [1.0, 1.0, 1.0]
    # a single transition without a batch dimension still scores (one V_omega pass for both)
    f1 = n.score(obs[1], torch.zeros(2), obs[0], torch.tensor([False]))
    fb = n.score(obs[1:], torch.zeros(1, 2), obs[:1], torch.tensor([[False]]))
    assert f1.shape == (1,) and torch.allclose(f1, fb[0])
