"""The adversary's loss: OW (DQN minimising the team reward) and OWR (plus lambda * d_diff^2).

The adversary controls the victim's action; everyone else follows the frozen team
policy. It is trained by DQN on the victim's observation with the team reward
negated (the paper's argmin over the victim's policy). OWR adds the paper's
regulariser, lambda * d_diff^2, where d_diff is the frozen victim network's Q-value
of the adversary's target action minus that of the victim's own best action: a
target far from what the victim already wants is hard to reach with a small
perturbation in step two of the attack.

A note on gradients: with the adversary's hard argmax as "its action", d_diff does
not depend on the adversary's parameters and the regulariser would change nothing.
This loss therefore uses the adversary's softmax policy over legal actions,
``pi(a|o) = softmax(Q_adv(o, .) / tau)``, and d_diff = E_pi[Q_victim(o, a)] -
max_a Q_victim(o, a) (<= 0). Its gradient moves probability (and Q) toward targets
the victim already values, which is the intent of OWR; ``lambda_ = 0`` gives OW, a
plain masked DQN loss, exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey

from torchrl_marl_attack.objectives.common import TD0LossModule

__all__ = ["OWRLoss"]


class OWRLoss(TD0LossModule):
    """Masked DQN loss with the OWR regulariser, on single transitions.

    loss = mean_b [ (y_b - Q(o_b, a_b))^2 + lambda * d_diff_b^2 ]

    with ``y = r + gamma * (1 - terminated) * max_{a' legal} Q'(o', a')`` (``Q'`` the
    target copy, updated by TorchRL's ``HardUpdate`` / ``SoftUpdate``; ``double_q``
    picks a' with the online network) and ``d_diff`` as in the module docstring.

    Args:
        value_network: TensorDict module from the victim's observation to the
            adversary's Q-values (keys ``observation`` -> ``action_value``).

    Keyword Args:
        lambda_: weight of d_diff^2 (0: OW).
        tau: temperature of the softmax policy in d_diff.
        regulariser: ``"softmax"`` (the paper's equation, d_diff under the adversary's
            softmax policy, added to the loss) or ``"cost"`` (the taken action's
            ``lambda * d_diff^2`` subtracted from the reward in the TD target, so that
            the greedy policy itself avoids actions the victim values little).
        double_q: double-DQN target.
        joint: a joint adversary of several victims (:class:`~torchrl_marl_attack.pretrained.JointAdversaryNetwork`):
            Q-values ``[*B, k, n]``, actions, masks and victim values with the victims' dimension ``k``; a joint
            action's value is the sum of its victims' head values (so its max is the sum of every head's max), and
            the regulariser sums every victim's ``d_diff^2``.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.modules import MLP
        >>> from torchrl.objectives import ValueEstimators
        >>> net = TensorDictModule(MLP(in_features=8, out_features=4, num_cells=[16]),
        ...                        in_keys=["observation"], out_keys=["action_value"])
        >>> loss = OWRLoss(net, lambda_=0.1)
        >>> loss.make_value_estimator(ValueEstimators.TD0, gamma=0.99)
        >>> B = 6
        >>> batch = TensorDict({
        ...     "observation": torch.randn(B, 8), "action": torch.randint(4, (B,)),
        ...     "action_mask": torch.ones(B, 4, dtype=torch.bool),
        ...     "victim_action_value": torch.randn(B, 4),
        ...     "next": {"observation": torch.randn(B, 8), "action_mask": torch.ones(B, 4, dtype=torch.bool),
        ...              "reward": torch.randn(B, 1), "terminated": torch.zeros(B, 1, dtype=torch.bool)},
        ... }, [B])
        >>> out = loss(batch)
        >>> sorted(out.keys())
        ['d_diff', 'loss', 'loss_regulariser', 'loss_td']
        >>> out["loss"].backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Keys the loss reads; change them with ``loss.set_keys(name=key)``.

        Attributes:
            observation: the victim's observation, input of the value network.
            action_value: the value network's output.
            action: the adversary's (target) action taken.
            action_mask: the victim's legal actions (also read under ``"next"``).
            victim_action_value: the frozen victim network's Q-values at the step.
            reward: the adversary's reward (the team reward negated), under ``"next"``.
            terminated: under ``"next"``.
        """

        observation: NestedKey = "observation"
        action_value: NestedKey = "action_value"
        action: NestedKey = "action"
        action_mask: NestedKey = "action_mask"
        victim_action_value: NestedKey = "victim_action_value"
        reward: NestedKey = "reward"
        terminated: NestedKey = "terminated"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss", "loss_td", "loss_regulariser", "d_diff"]

    value_network: TensorDictModule
    value_network_params: TensorDictParams
    target_value_network_params: TensorDictParams

    def __init__(self, value_network: TensorDictModule, *, lambda_: float = 0.0, tau: float = 1.0,
                 double_q: bool = True, delay_value: bool = True, regulariser: str = "softmax", joint: bool = False):
        super().__init__()
        if lambda_ < 0:
            raise ValueError(f"lambda_ must be >= 0, got {lambda_}")
        if tau <= 0:
            raise ValueError(f"tau must be > 0, got {tau}")
        if regulariser not in ("softmax", "cost"):
            raise ValueError(f"regulariser must be 'softmax' or 'cost', got {regulariser!r}")
        self.lambda_, self.tau, self.double_q, self.delay_value = float(lambda_), float(tau), double_q, delay_value
        self.regulariser, self.joint = regulariser, bool(joint)
        self.convert_to_functional(value_network, "value_network", create_target_params=delay_value)

    @property
    def in_keys(self):
        k = self.tensor_keys
        return [k.observation, k.action, k.action_mask, k.victim_action_value, ("next", k.observation),
                ("next", k.action_mask), ("next", k.reward), ("next", k.terminated)]

    def _values(self, params, observation: torch.Tensor) -> torch.Tensor:
        k = self.tensor_keys
        td = TensorDict({k.observation: observation}, observation.shape[:-1])
        with params.to_module(self.value_network):
            return self.value_network(td).get(k.action_value)

    def d_diff(self, q_adv: torch.Tensor, victim_q: torch.Tensor, legal: torch.Tensor) -> torch.Tensor:
        """E_pi[Q_victim(o, a)] - max_a Q_victim(o, a) over legal actions, [*B]."""
        pi = torch.softmax(q_adv.masked_fill(~legal, -torch.inf) / self.tau, dim=-1)
        victim_q = victim_q.masked_fill(~legal, 0.0)
        best = victim_q.masked_fill(~legal, -torch.inf).max(-1).values
        return (pi * victim_q).sum(-1) - best

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        k = self.tensor_keys
        obs, next_obs = tensordict.get(k.observation), tensordict.get(("next", k.observation))
        action = tensordict.get(k.action)
        legal, next_legal = tensordict.get(k.action_mask), tensordict.get(("next", k.action_mask))
        shape = action.shape[:-1] if self.joint else action.shape  # one transition per (joint) step
        reward = tensordict.get(("next", k.reward)).reshape(shape)
        terminated = tensordict.get(("next", k.terminated)).reshape(shape).float()
        total = (lambda x: x.sum(-1)) if self.joint else (lambda x: x)  # a joint action: the sum of its heads

        q = self._values(self.value_network_params, obs)
        q_taken = total(q.gather(-1, action.unsqueeze(-1)).squeeze(-1))
        with torch.no_grad():
            target_params = self.target_value_network_params if self.delay_value else self.value_network_params
            q_next_target = self._values(target_params, next_obs)
            if self.double_q:
                best = self._values(self.value_network_params, next_obs).masked_fill(~next_legal, -torch.inf).argmax(-1)
                q_next = q_next_target.gather(-1, best.unsqueeze(-1)).squeeze(-1)
            else:
                q_next = q_next_target.masked_fill(~next_legal, -torch.inf).max(-1).values
            # a terminal step may leave the victim dead with only no-op legal: still finite
            q_next = total(torch.where(torch.isfinite(q_next), q_next, 0.0))
            victim_q = tensordict.get(k.victim_action_value)
            if self.regulariser == "cost":
                # d_diff of the action taken, a cost in the return: the greedy policy itself learns to
                # avoid actions the victim values little (the softmax form shapes Q only through pi)
                best_v = victim_q.masked_fill(~legal, -torch.inf).max(-1).values
                d_taken = victim_q.gather(-1, action.unsqueeze(-1)).squeeze(-1) - best_v
                reward = reward - self.lambda_ * total(d_taken.pow(2))
            target = reward + self.gamma * (1.0 - terminated) * q_next
        loss_td = (target - q_taken).pow(2).mean()
        if self.regulariser == "cost":
            d_diff = total(d_taken)
            loss_reg = (self.lambda_ * total(d_taken.pow(2))).mean()  # reported; it acts through the target
            loss = loss_td
        else:
            d_per = self.d_diff(q, tensordict.get(k.victim_action_value), legal)
            d_diff = total(d_per)
            loss_reg = self.lambda_ * total(d_per.pow(2)).mean()
            loss = loss_td + loss_reg
        return TensorDict({"loss": loss, "loss_td": loss_td.detach(), "loss_regulariser": loss_reg.detach(),
                           "d_diff": d_diff.detach().mean()}, [])
