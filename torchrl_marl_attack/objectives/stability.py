"""Victim-level robustness: keep each agent's greedy action inside the perturbation budget.

In the spirit of SA-DQN's regulariser (Zhang et al. 2020, "Robust Deep RL against Adversarial
Perturbations on State Observations"), with the project's own crafters as the inner
maximisation instead of a convex relaxation: for agents' steps sampled from the replayed
episodes, the crafter (d-JSMA by default, within a per-step L1 budget) looks for an
observation that lures the agent into a target (its Local Worst action by default), from the
GRU state the agent had at that step; the loss is a hinge on the margin of the clean greedy
action ``a*`` on the crafted observation ``x'``::

    loss = mean over samples of relu(kappa - (Q(x', a*) - max_{a legal, a != a*} Q(x', a)))

so that the attacker needs a larger perturbation than the budget to change the action. The
crafting itself is not differentiated (the perturbation is a constant, as in adversarial
training); the hinge's gradient reaches the shared agent network. Add it to
:class:`~torchrl_marl_attack.objectives.RecurrentQMixerLoss`'s loss with a weight
(``train_team``'s ``stability`` config).

    >>> import torch
    >>> from torchrl_marl_attack.attacks import make_crafter
    >>> from torchrl_marl_attack.modules import AgentQNetwork
    >>> net = AgentQNetwork(obs_dim=6, n_actions=4, n_agents=2)
    >>> loss = ActionStabilityLoss(net, make_crafter("itfgsm", epsilon=0.3), samples=8)
    >>> from tensordict import TensorDict
    >>> batch = TensorDict({"agents": {"observation": torch.rand(2, 5, 2, 6) * 2 - 1,
    ...                                "action_mask": torch.ones(2, 5, 2, 4, dtype=torch.bool)},
    ...                     ("collector", "mask"): torch.ones(2, 5, dtype=torch.bool)}, [2, 5])
    >>> out = loss(batch)
    >>> out["loss_stability"].backward()
    >>> sorted(out.keys())
    ['loss_stability', 'stability_flipped', 'stability_margin']
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from torchrl_marl_attack.attacks.crafters import Crafter, legal_argmax

__all__ = ["ActionStabilityLoss", "STABILITY_TARGETS"]

#: which action the crafter aims at: ``lw`` the agent's worst legal action, ``runner_up`` its second best
STABILITY_TARGETS = ("lw", "runner_up")


class ActionStabilityLoss(LossModule):
    """Hinge on the greedy action's margin under the crafter's perturbation (module docstring).

    Args:
        qnet: the shared :class:`~torchrl_marl_attack.modules.AgentQNetwork` (the team's; its
            parameters are the ones :class:`RecurrentQMixerLoss` trains).
        crafter: a targeted crafter with its budget (e.g. ``make_crafter("djsma", max_l1=16)``).
        margin: ``kappa``, the margin the hinge asks for.
        samples: agent steps per batch (alive agents with a choice, valid steps), drawn uniformly.
        target: one of :data:`STABILITY_TARGETS`.
        seed: seed of the draws.
    """

    @dataclass
    class _AcceptedKeys:
        """Keys the loss reads; change them with ``loss.set_keys(name=key)``.

        Attributes:
            observation: agents' observations. Default ``("agents", "observation")``.
            action_mask: agents' legal actions. Default ``("agents", "action_mask")``.
            mask: valid (non-padding) steps. Default ``("collector", "mask")``.
        """

        observation: NestedKey = ("agents", "observation")
        action_mask: NestedKey = ("agents", "action_mask")
        mask: NestedKey = ("collector", "mask")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_stability", "stability_margin", "stability_flipped"]

    def __init__(self, qnet, crafter: Crafter, *, margin: float = 0.1, samples: int = 256, target: str = "lw",
                 seed: int = 0):
        super().__init__()
        if target not in STABILITY_TARGETS:
            raise ValueError(f"unknown stability target {target!r}; choose one of {list(STABILITY_TARGETS)}")
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
            raise ValueError(f"samples must be an integer >= 1, got {samples!r}")
        if margin < 0:
            raise ValueError(f"margin must be >= 0, got {margin!r}")
        self.qnet, self.crafter = qnet, crafter
        self.margin, self.samples, self.target, self.seed = float(margin), samples, target, seed
        self._generator = None

    @property
    def in_keys(self):
        k = self.tensor_keys
        return [k.observation, k.action_mask, k.mask]

    def _draw(self, n: int, device) -> torch.Tensor:
        if self._generator is None or self._generator.device != torch.device(device):
            self._generator = torch.Generator(device=device)
            self._generator.manual_seed(self.seed)
        return torch.randperm(n, generator=self._generator, device=device)[: self.samples]

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        k = self.tensor_keys
        obs = tensordict.get(k.observation)  # [B, T, A, D]
        legal = tensordict.get(k.action_mask)  # [B, T, A, n]
        valid = tensordict.get(k.mask)  # [B, T]
        with torch.no_grad():
            hidden = self.qnet.hidden_states(obs)  # [B, T, A, H] or None
        rows = (valid[..., None] & (legal.sum(-1) > 1)).reshape(-1).nonzero().squeeze(1)  # alive, with a choice
        zero = obs.new_zeros(())
        if rows.numel() == 0:
            return TensorDict({"loss_stability": zero, "stability_margin": zero, "stability_flipped": zero}, [])
        rows = rows[self._draw(rows.numel(), obs.device)]
        x = obs.reshape(-1, obs.shape[-1])[rows]
        mask = legal.reshape(-1, legal.shape[-1])[rows]
        step = {"observation": x[:, None]}
        if hidden is not None:
            step["rnn_hidden"] = hidden.reshape(-1, hidden.shape[-1])[rows][:, None]
        q_fn = self.qnet.agent_q_function(TensorDict({"agents": step}, [len(rows)]), 0)
        index = torch.arange(len(rows), device=obs.device)
        with torch.no_grad():
            q = q_fn(x, index)
            best = legal_argmax(q, mask)
            if self.target == "lw":
                target = q.masked_fill(~mask, torch.inf).argmin(-1)
            else:
                others = mask.clone()
                others[index, best] = False
                target = q.masked_fill(~others, -torch.inf).argmax(-1)
            crafted = self.crafter(x, target, q_fn, action_mask=mask)
        q_adv = q_fn(crafted.x.detach(), index)  # differentiable in the network's parameters
        rival = mask.clone()
        rival[index, best] = False
        gap = q_adv.gather(-1, best[:, None]).squeeze(-1) - q_adv.masked_fill(~rival, -torch.inf).amax(-1)
        loss = torch.relu(self.margin - gap).mean()
        return TensorDict({"loss_stability": loss, "stability_margin": gap.detach().mean(),
                           "stability_flipped": crafted.success.float().mean()}, [])
