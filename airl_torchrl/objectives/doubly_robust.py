"""The doubly-robust critic target of thesis chapter 4 for DDPG and TD3.

Auxiliary networks (400-400-300 ReLU each, section 4.4), trained on replay batches:

    R_hat(s, a):  L = E[(R_hat(s, a) - r)^2]                                       (eq. 4.17)
    Q_hat(s, a):  L = E[(Q_hat(s, a) - [R_hat'(s, a) + gamma (1 - d) Q_hat'(s', pi'(s'))])^2]  (4.18)
    V_hat(s):     L = E[(V_hat(s) - Q_hat'(s, pi'(s)))^2]            (default: V^pi(s) = Q^pi(s, pi(s)))
                  L = E[(V_hat(s) - [R_hat'(s, pi'(s)) + gamma (1 - d) V_hat'(s')])^2]
                                                        (``v_hat_target="td"``, the thesis' recipe)
The "td" target mixes pi's reward at s with the *behaviour* action's next state s', so it is
not a Bellman target for V^pi; it is offered for reproducing the thesis.

with pi' the target policy of the DDPG/TD3 loss and ' marking soft-updated target networks
(every auxiliary network has one; the thesis' code never updated them). The critic target of
eq. 4.14-4.19 is the usual TD target with a control variate C added:

    y = r + gamma (1 - d) Q'(s', pi'(s')) + C,   C = Q_hat'(s, a) - V_hat'(s)   ("advantage")
                                                 C = Q_hat'(s, a)               ("q_only")

Since C does not depend on s', adding it to the reward gives exactly this target inside TorchRL's
``DDPGLoss`` and ``TD3Loss`` (TD3 keeps its twin-min over Q'): :meth:`augment` returns a copy of
the batch with ``("next", "reward") = r + C``. :class:`DoublyRobustCritic` is a TorchRL
``LossModule`` whose ``loss_r_hat``, ``loss_q_hat`` and ``loss_v_hat`` train the auxiliary
networks on the batch's own reward (the one before augmentation).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torchrl.data import TensorSpec
from torchrl.objectives import LossModule, SoftUpdate

from airl_torchrl.modules.networks import make_qvalue, make_state_value
from airl_torchrl.objectives._batch import key_entry, one_row_per_transition

VARIANTS = ("advantage", "q_only")
V_HAT_TARGETS = ("q_hat", "td")


class DoublyRobustCritic(LossModule):
    @dataclass
    class _AcceptedKeys:
        observation: NestedKey = "observation"
        action: NestedKey = "action"
        reward: NestedKey = ("next", "reward")
        next_observation: NestedKey = ("next", "observation")
        terminated: NestedKey = ("next", "terminated")

    default_keys = _AcceptedKeys
    out_keys = ["loss_r_hat", "loss_q_hat", "loss_v_hat", "control_variate"]
    r_hat_network: TensorDictModule
    q_hat_network: TensorDictModule
    v_hat_network: TensorDictModule
    r_hat_network_params: TensorDictParams
    q_hat_network_params: TensorDictParams
    v_hat_network_params: TensorDictParams
    target_r_hat_network_params: TensorDictParams
    target_q_hat_network_params: TensorDictParams
    target_v_hat_network_params: TensorDictParams

    def __init__(self, observation_spec: TensorSpec, action_spec: TensorSpec,
                 target_policy: Callable[[torch.Tensor], torch.Tensor], gamma: float,
                 variant: str = "advantage", hidden: Sequence[int] = (400, 400, 300),
                 activation: str = "relu", v_hat_target: str = "q_hat"):
        super().__init__()
        if variant not in VARIANTS:
            raise ValueError(f"doubly-robust variant must be one of {VARIANTS}, got {variant!r}")
        if v_hat_target not in V_HAT_TARGETS:
            raise ValueError(f"v_hat_target must be one of {V_HAT_TARGETS}, got {v_hat_target!r}")
        self.variant, self.gamma, self.v_hat_target = variant, float(gamma), v_hat_target
        self.__dict__["target_policy"] = target_policy  # pi' of the DDPG/TD3 loss (not trained here)
        kw = dict(hidden=hidden, activation=activation)
        for name, module in (("r_hat", make_qvalue(observation_spec, action_spec, out_key="r_hat", **kw)),
                             ("q_hat", make_qvalue(observation_spec, action_spec, out_key="q_hat", **kw)),
                             ("v_hat", make_state_value(observation_spec, out_key="v_hat", **kw))):
            self.convert_to_functional(module, f"{name}_network", create_target_params=True)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self):
        k = self.tensor_keys
        return [k.observation, k.action, k.reward, k.next_observation, k.terminated]

    def _net(self, name: str, obs, act=None, target: bool = False) -> torch.Tensor:
        # the auxiliary networks are this loss' own: they read their own keys, whatever the
        # batch's are called (set_keys)
        module = getattr(self, f"{name}_network")
        td = TensorDict(dict(zip(module.in_keys, (obs,) if act is None else (obs, act))),
                        obs.shape[:-1])
        params = getattr(self, f"{'target_' if target else ''}{name}_network_params")
        with params.to_module(module):
            return module(td).get(name)

    @torch.no_grad()
    def control_variate(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """C(s, a) from the target auxiliary networks."""
        q_hat = self._net("q_hat", obs, act, target=True)
        if self.variant == "q_only":
            return q_hat
        return q_hat - self._net("v_hat", obs, target=True)

    def forward(self, batch: TensorDictBase) -> TensorDictBase:
        batch = one_row_per_transition(batch)
        obs, act, nobs, r, terminated = (key_entry(self, batch, name) for name in (
            "observation", "action", "next_observation", "reward", "terminated"))
        r, not_done = r.reshape(-1, 1), 1.0 - terminated.reshape(-1, 1).to(obs.dtype)
        with torch.no_grad():
            next_act, act_pi = self.target_policy(nobs), self.target_policy(obs)
            y_q = self._net("r_hat", obs, act, True) + self.gamma * not_done * self._net("q_hat", nobs, next_act, True)
            if self.v_hat_target == "q_hat":
                y_v = self._net("q_hat", obs, act_pi, True)
            else:
                y_v = self._net("r_hat", obs, act_pi, True) + self.gamma * not_done * self._net("v_hat", nobs, target=True)
        loss_r = (self._net("r_hat", obs, act) - r).pow(2).mean()
        loss_q = (self._net("q_hat", obs, act) - y_q).pow(2).mean()
        loss_v = (self._net("v_hat", obs) - y_v).pow(2).mean()
        return TensorDict({"loss_r_hat": loss_r, "loss_q_hat": loss_q, "loss_v_hat": loss_v,
                           "control_variate": self.control_variate(obs, act).mean()}, [])

    @torch.no_grad()
    def augment(self, batch: TensorDictBase) -> TensorDictBase:
        """A copy of ``batch`` whose reward is r + C (the batch itself is not modified)."""
        r = key_entry(self, batch, "reward")
        c = self.control_variate(key_entry(self, batch, "observation"), key_entry(self, batch, "action"))
        out = batch.copy()
        out.set("next", out.get("next").copy())
        out.set(self.tensor_keys.reward, r + c.reshape(r.shape))  # [B] rewards stay [B]
        return out


class DoublyRobustUpdate:
    """Trains a :class:`DoublyRobustCritic` (Adam + soft targets) and augments batches; plugs
    into :class:`~airl_torchrl.agents.OffPolicyAgent` as its ``critic_target_augmenter``."""

    def __init__(self, critic: DoublyRobustCritic, lr: float = 1e-3, tau: float = 0.005):
        self.critic = critic
        self.optimizer = torch.optim.Adam(critic.parameters(), lr=lr)
        self.target_updater = SoftUpdate(critic, tau=tau)

    @property
    def in_keys(self) -> list:
        """What it reads of a batch."""
        return self.critic.in_keys

    def __call__(self, batch: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        augmented = self.critic.augment(batch)
        losses = self.critic(batch)
        self.optimizer.zero_grad(set_to_none=True)
        (losses["loss_r_hat"] + losses["loss_q_hat"] + losses["loss_v_hat"]).backward()
        self.optimizer.step()
        self.target_updater.step()
        return augmented, losses.detach()

    def state_dict(self) -> dict:
        return {"critic": self.critic.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.critic.load_state_dict(state["critic"])
        self.optimizer.load_state_dict(state["optimizer"])


def target_policy_of(loss: LossModule, obs_key: str = "observation") -> Callable:
    """pi'(s) of a TorchRL DDPGLoss/TD3Loss: its actor evaluated with the target parameters."""
    def pi(obs: torch.Tensor) -> torch.Tensor:
        with loss.target_actor_network_params.to_module(loss.actor_network):
            return loss.actor_network(TensorDict({obs_key: obs}, obs.shape[:-1])).get("action")
    return pi
