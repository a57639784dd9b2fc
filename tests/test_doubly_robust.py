"""Doubly-robust critic target (thesis chapter 4) against hand computations."""
import pytest
import torch
from tensordict import TensorDict

from airl_torchrl import make_env
from airl_torchrl.agents import AgentConfig, make_agent
from airl_torchrl.objectives.doubly_robust import DoublyRobustCritic, DoublyRobustUpdate

GAMMA = 0.9


@pytest.fixture(scope="module")
def env():
    return make_env("Pendulum-v1", seed=0)  # obs 3, action 1


def set_linear(critic, name, weight, bias, target=True):
    """Give the (linear) auxiliary network ``name`` set weights, online and target."""
    for prefix in ("", "target_") if target else ("",):
        params = getattr(critic, f"{prefix}{name}_network_params")
        leaves = dict(params.flatten_keys().items())
        w_key = next(k for k in leaves if k.endswith("weight"))
        b_key = next(k for k in leaves if k.endswith("bias"))
        leaves[w_key].data.copy_(torch.tensor([weight]))
        leaves[b_key].data.fill_(bias)


def linear_critic(env, variant, policy=lambda obs: 0.5 * obs[..., :1], v_hat_target="q_hat"):
    c = DoublyRobustCritic(env.observation_spec["observation"], env.action_spec_unbatched,
                           policy, GAMMA, variant, hidden=(), v_hat_target=v_hat_target)
    set_linear(c, "r_hat", [1.0, 0.0, 0.0, 2.0], 0.1)     # R_hat = s0 + 2a + 0.1
    set_linear(c, "q_hat", [0.0, 1.0, 0.0, -1.0], 0.2)    # Q_hat = s1 - a + 0.2
    set_linear(c, "v_hat", [0.5, 0.5, 0.0], -0.3)         # V_hat = 0.5 s0 + 0.5 s1 - 0.3
    return c


def batch(terminated=(False, True)):
    n = len(terminated)
    return TensorDict({
        "observation": torch.tensor([[1.0, 2.0, 3.0], [-1.0, 0.5, 0.0]]),
        "action": torch.tensor([[0.5], [-1.0]]),
        ("next", "observation"): torch.tensor([[0.0, 1.0, 1.0], [2.0, -2.0, 1.0]]),
        ("next", "reward"): torch.tensor([[1.0], [-2.0]]),
        ("next", "terminated"): torch.tensor(terminated).reshape(n, 1),
        ("next", "done"): torch.tensor(terminated).reshape(n, 1)}, [n])


R = lambda s, a: s[0] + 2 * a + 0.1  # noqa: E731
Q = lambda s, a: s[1] - a + 0.2  # noqa: E731
V = lambda s: 0.5 * s[0] + 0.5 * s[1] - 0.3  # noqa: E731
PI = lambda s: 0.5 * s[0]  # noqa: E731


@pytest.mark.parametrize("variant", ["advantage", "q_only"])
def test_control_variate_and_augmented_reward(env, variant):
    c = linear_critic(env, variant)
    b = batch()
    out = c.augment(b)
    for i in range(2):
        s, a, r = b["observation"][i].tolist(), b["action"][i].item(), b["next", "reward"][i].item()
        cv = Q(s, a) - V(s) if variant == "advantage" else Q(s, a)
        assert out["next", "reward"][i].item() == pytest.approx(r + cv, abs=1e-5)
    assert b["next", "reward"][0].item() == 1.0  # the input batch is not modified


@pytest.mark.parametrize("v_hat_target", ["q_hat", "td"])
def test_auxiliary_losses_match_eq_4_17_and_4_18(env, v_hat_target):
    c = linear_critic(env, "advantage", v_hat_target=v_hat_target)
    b = batch(terminated=(False, True))
    out = c(b)
    lr = lq = lv = 0.0
    for i in range(2):
        s, a = b["observation"][i].tolist(), b["action"][i].item()
        s2, r = b["next", "observation"][i].tolist(), b["next", "reward"][i].item()
        nd = 0.0 if i == 1 else 1.0  # the terminal transition does not bootstrap
        lr += (R(s, a) - r) ** 2
        lq += (Q(s, a) - (R(s, a) + GAMMA * nd * Q(s2, PI(s2)))) ** 2
        if v_hat_target == "q_hat":  # V^pi(s) = Q^pi(s, pi(s))
            lv += (V(s) - Q(s, PI(s))) ** 2
        else:  # the thesis' recipe: pi's reward at s, the behaviour action's s'
            lv += (V(s) - (R(s, PI(s)) + GAMMA * nd * V(s2))) ** 2
    assert out["loss_r_hat"].item() == pytest.approx(lr / 2, rel=1e-5)
    assert out["loss_q_hat"].item() == pytest.approx(lq / 2, rel=1e-5)
    assert out["loss_v_hat"].item() == pytest.approx(lv / 2, rel=1e-5)


def test_renamed_batch_keys_give_the_same_losses_and_augmentation(env):
    """set_keys renames what is read from the batch; the auxiliary networks keep reading their
    own keys. A missing entry is named."""
    c = linear_critic(env, "advantage")
    want, want_aug = c(batch()), c.augment(batch())
    b = batch()
    renamed = TensorDict({"obs": b["observation"], "act": b["action"],
                          ("next", "obs"): b["next", "observation"], ("next", "r"): b["next", "reward"],
                          ("next", "term"): b["next", "terminated"]}, [2])
    c.set_keys(observation="obs", action="act", next_observation=("next", "obs"),
               reward=("next", "r"), terminated=("next", "term"))
    out = c(renamed)
    for k in ("loss_r_hat", "loss_q_hat", "loss_v_hat", "control_variate"):
        torch.testing.assert_close(out[k], want[k])
    torch.testing.assert_close(c.augment(renamed)["next", "r"], want_aug["next", "reward"])
    del renamed["next", "term"]
    with pytest.raises(KeyError, match="next/term .*terminated key"):
        c(renamed)


def test_r_hat_regression_drives_its_loss_down(env):
    torch.manual_seed(0)
    c = DoublyRobustCritic(env.observation_spec["observation"], env.action_spec_unbatched,
                           lambda o: torch.zeros(*o.shape[:-1], 1), GAMMA, hidden=(32, 32))
    upd = DoublyRobustUpdate(c, lr=1e-3)
    g = torch.Generator().manual_seed(0)
    obs, act = torch.randn(128, 3, generator=g), torch.rand(128, 1, generator=g) * 4 - 2
    b = TensorDict({"observation": obs, "action": act, ("next", "observation"): torch.randn(128, 3, generator=g),
                    ("next", "reward"): (obs[:, :1] * act - obs[:, 1:2] ** 2),
                    ("next", "terminated"): torch.zeros(128, 1, dtype=torch.bool)}, [128])
    first = c(b)["loss_r_hat"].item()
    for _ in range(300):
        _, losses = upd(b)
    assert losses["loss_r_hat"].item() < 0.1 * first


def test_auxiliary_targets_move_with_soft_updates(env):
    torch.manual_seed(0)
    c = DoublyRobustCritic(env.observation_spec["observation"], env.action_spec_unbatched,
                           lambda o: torch.zeros(*o.shape[:-1], 1), GAMMA, hidden=(8,))
    tau = 0.1
    upd = DoublyRobustUpdate(c, lr=1e-2, tau=tau)
    flat = lambda p: torch.cat([x.detach().reshape(-1) for x in p.flatten_keys().values()]).clone()  # noqa: E731
    before = {n: flat(getattr(c, f"target_{n}_network_params")) for n in ("r_hat", "q_hat", "v_hat")}
    upd(batch())
    for n in ("r_hat", "q_hat", "v_hat"):
        online = flat(getattr(c, f"{n}_network_params"))
        torch.testing.assert_close(flat(getattr(c, f"target_{n}_network_params")),
                                   (1 - tau) * before[n] + tau * online)


def test_dr_ddpg_and_ddpg_share_everything_but_the_critic_target(env):
    torch.manual_seed(3)
    plain = make_agent(env, AgentConfig(algorithm="ddpg", hidden=(16, 16)))
    torch.manual_seed(3)
    dr = make_agent(env, AgentConfig(algorithm="ddpg", hidden=(16, 16), doubly_robust="q_only",
                                     dr_hidden=(8,)))
    for a, b in zip(plain.loss.parameters(), dr.loss.parameters()):
        torch.testing.assert_close(a, b)  # same seed: same actor, critic and targets
    b = batch(terminated=(False, True))
    cv = dr.critic_target_augmenter.critic.control_variate(b["observation"], b["action"])
    out_plain, out_dr = plain.update(b.clone()), dr.update(b.clone())
    # y_DR = r + gamma (1 - d) Q'(s', pi'(s')) + Q_hat'(s, a): the plain target plus C, also
    # for the terminal transition (which bootstraps neither)
    torch.testing.assert_close(out_dr["target_value"], out_plain["target_value"] + cv.squeeze(-1))
    torch.testing.assert_close(out_dr["loss_actor"], out_plain["loss_actor"])
    torch.testing.assert_close(out_dr["pred_value"], out_plain["pred_value"])


def test_td3_keeps_twin_critics_with_dr(env):
    agent = make_agent(env, AgentConfig(algorithm="td3", hidden=(16, 16), doubly_robust="advantage",
                                        dr_hidden=(8,)))
    out = agent.update(batch())
    assert out["pred_value"].shape[0] == 2 and "loss_q_hat" in out.keys()


def test_the_critic_declares_its_networks(env, recwarn):
    """TorchRL warns about networks a LossModule does not annotate; this one annotates all."""
    linear_critic(env, "advantage")
    assert not [w for w in recwarn if "annotations" in str(w.message)]


def test_bad_dr_config():
    with pytest.raises(ValueError, match="doubly_robust must be one of"):
        AgentConfig(algorithm="td3", doubly_robust="triple")
    with pytest.raises(ValueError, match="DDPG and TD3"):
        AgentConfig(algorithm="sac", doubly_robust="advantage")
    env = make_env("Pendulum-v1")
    with pytest.raises(ValueError, match="v_hat_target"):
        DoublyRobustCritic(env.observation_spec["observation"], env.action_spec_unbatched,
                           lambda o: o[..., :1], GAMMA, v_hat_target="mc")
