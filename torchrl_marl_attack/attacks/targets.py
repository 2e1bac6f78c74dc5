"""Attack step 1: which action should the victim be lured into?

Each target policy is a TensorDict module with one job: read what it needs about the
victim (its action mask, its Q-values, the team's chosen Q-values, the state) and
write the victim's target action to ``("attack", "target_action")`` ([*B] long),
always a legal action under the victim's mask (which it also writes, to
``("attack", "victim_action_mask")``).

* :class:`RandomTarget`: a uniformly random legal action;
* :class:`LocalWorstTarget` (LW): the legal action with the lowest victim Q-value;
* :class:`QMixWorstTarget`: each legal victim action's Q-value fed through the
  team's mixer with the other agents' chosen Q-values and the state; the action of
  the lowest Q_total (the paper omits the max over the victim's actions);
* :class:`LearnedTarget`: the greedy action of a learned adversary Q-network (OW,
  OWR) on the victim's observation.

They read the team's Q-values on the *clean* observations, ``("agents",
"action_value")`` and ``("agents", "chosen_action_value")``, which the team policy
(:func:`~torchrl_marl_attack.modules.make_team_policy`) writes; place them after it.
:class:`DirectControl` then overrides the victim's action with the target (the upper
bound of the two-step attack).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_marl_attack.modules.heuristic import sample_legal

__all__ = ["TargetPolicy", "RandomTarget", "LocalWorstTarget", "QMixWorstTarget", "LearnedTarget", "DirectControl",
           "TARGET_KEY", "VICTIM_MASK_KEY", "ADVERSARY_VALUE_KEY"]

from torchrl_marl_attack.keys import (ACTION_KEY, ADVERSARY_VALUE_KEY, CHOSEN_KEY, MASK_KEY,
                                      TARGET_KEY, VALUE_KEY, VICTIM_MASK_KEY)


def _check_victim(victim: int, n_agents: int | None) -> int:
    if isinstance(victim, bool) or not isinstance(victim, int) or victim < 0:
        raise ValueError(f"victim must be an agent index >= 0, got {victim!r}")
    if n_agents is not None and victim >= n_agents:
        raise ValueError(f"victim {victim} is outside the team of {n_agents} agents (valid: 0..{n_agents - 1})")
    return victim


class TargetPolicy(TensorDictModuleBase):
    """Base class: the victim's index, its mask, and the output key.

    Args:
        victim: index of the attacked agent in the team.
        n_agents: team size, to refuse a victim outside it early (optional).
    """

    out_keys = [TARGET_KEY, VICTIM_MASK_KEY]

    def __init__(self, victim: int = 0, n_agents: int | None = None):
        super().__init__()
        self.victim = _check_victim(victim, n_agents)

    def victim_mask(self, tensordict: TensorDictBase) -> torch.Tensor:
        mask = tensordict.get(MASK_KEY, None)
        if mask is None:  # an env without action masks (e.g. VMAS): every action is legal
            values = tensordict.get(VALUE_KEY, None)
            if values is None:
                raise KeyError(f"{type(self).__name__} needs {MASK_KEY} or {VALUE_KEY} to know the victim's actions; "
                               "place it after the team policy")
            mask = torch.ones_like(values, dtype=torch.bool)
        if self.victim >= mask.shape[-2]:
            raise ValueError(f"victim {self.victim} is outside the team of {mask.shape[-2]} agents")
        return mask[..., self.victim, :]

    def choose(self, tensordict: TensorDictBase, mask: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        mask = self.victim_mask(tensordict)
        tensordict.set(TARGET_KEY, self.choose(tensordict, mask))
        tensordict.set(VICTIM_MASK_KEY, mask)  # for exploration over the victim's legal actions
        return tensordict


class RandomTarget(TargetPolicy):
    """A uniformly random legal action for the victim.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> mask = torch.tensor([[[True, False, True], [True, True, True]]])
        >>> td = TensorDict({"agents": {"action_mask": mask}}, [1])
        >>> RandomTarget(victim=0, seed=0)(td)["attack", "target_action"].item() in (0, 2)
        True
    """

    in_keys = [MASK_KEY]

    def __init__(self, victim: int = 0, n_agents: int | None = None, seed: int | None = None):
        super().__init__(victim, n_agents)
        self.generator = torch.Generator().manual_seed(seed) if seed is not None else None

    def choose(self, tensordict, mask):
        return sample_legal(mask.cpu(), self.generator).to(mask.device)


class LocalWorstTarget(TargetPolicy):
    """Local Worst (LW): the victim's legal action with the lowest Q-value."""

    in_keys = [MASK_KEY, VALUE_KEY]

    def choose(self, tensordict, mask):
        q = tensordict.get(VALUE_KEY)[..., self.victim, :]
        return q.masked_fill(~mask, torch.inf).argmin(-1)


class QMixWorstTarget(TargetPolicy):
    """QMIX Worst: the victim action whose Q-value gives the team's lowest Q_total.

    For every action a of the victim, the mixer sees the other agents' chosen
    Q-values and ``Q_victim(a)`` in the victim's slot, with the state; illegal
    actions are excluded.

    Args:
        mixer: the team's mixer (a ``torchrl.modules`` ``QMixer`` / ``VDNMixer``, or
            a TensorDict module around one).
    """

    in_keys = [MASK_KEY, VALUE_KEY, CHOSEN_KEY, "state"]

    def __init__(self, mixer, victim: int = 0, n_agents: int | None = None):
        super().__init__(victim, n_agents)
        self.mixer = getattr(mixer, "module", mixer)

    def q_total_per_action(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Q_total for each victim action, [*B, n_actions]."""
        q = tensordict.get(VALUE_KEY)  # [*B, A, n]
        chosen = tensordict.get(CHOSEN_KEY)  # [*B, A, 1]
        n = q.shape[-1]
        candidates = chosen.unsqueeze(-3).expand(*chosen.shape[:-2], n, *chosen.shape[-2:]).clone()  # [*B, n, A, 1]
        candidates[..., self.victim, 0] = q[..., self.victim, :]
        state = tensordict.get("state")
        # TorchRL's QMixer reshapes with .view(): give it contiguous inputs
        state = state.unsqueeze(-2).expand(*state.shape[:-1], n, state.shape[-1]).contiguous()
        totals = self.mixer(candidates, state) if self.mixer.needs_state else self.mixer(candidates)
        return totals.squeeze(-1)

    def choose(self, tensordict, mask):
        return self.q_total_per_action(tensordict).masked_fill(~mask, torch.inf).argmin(-1)


class LearnedTarget(TargetPolicy):
    """The greedy legal action of a learned adversary (OW / OWR) on the victim's view.

    Args:
        adversary: a module mapping the victim's observation ``[*B, obs]`` to Q-values
            ``[*B, n_actions]`` of the adversary (higher: worse for the team).
        obs_key: where the victim's (clean) observation is read.
        state_key: also read the global state there (an adversary trained with
            ``use_state=true``; not in the paper, whose OW sees the victim's view only).
    """

    def __init__(self, adversary: torch.nn.Module, victim: int = 0, n_agents: int | None = None,
                 obs_key=("agents", "observation"), state_key=None):
        super().__init__(victim, n_agents)
        self.adversary = adversary
        self.obs_key, self.state_key = obs_key, state_key
        self.in_keys = [MASK_KEY, obs_key] + ([state_key] if state_key is not None else [])
        self.out_keys = [TARGET_KEY, VICTIM_MASK_KEY, ADVERSARY_VALUE_KEY]

    def adversary_input(self, tensordict) -> torch.Tensor:
        """The victim's observation, with the global state after it when ``state_key`` is set."""
        obs = tensordict.get(self.obs_key)[..., self.victim, :]
        if self.state_key is None:
            return obs
        return torch.cat([obs, tensordict.get(self.state_key)], dim=-1)

    def choose(self, tensordict, mask):
        q = self.adversary(self.adversary_input(tensordict))
        tensordict.set(ADVERSARY_VALUE_KEY, q.detach())  # what each action is worth to the adversary (attacks.timing)
        return q.masked_fill(~mask, -torch.inf).argmax(-1)


class DirectControl(TensorDictModuleBase):
    """Overrides the victim's action with ``("attack", "target_action")``.

    Place it after the team policy and a target policy; only the victim's entry of
    ``("agents", "action")`` changes, and only where ``("attack", "scheduled")`` is True
    when an :class:`~torchrl_marl_attack.attacks.timing.AttackTiming` wrote it.
    """

    in_keys = [ACTION_KEY, TARGET_KEY]
    out_keys = [ACTION_KEY]

    def __init__(self, victim: int = 0, n_agents: int | None = None):
        super().__init__()
        self.victim = _check_victim(victim, n_agents)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(ACTION_KEY).clone()
        target = tensordict.get(TARGET_KEY)
        scheduled = tensordict.get(("attack", "scheduled"), None)  # a timed attack (attacks.timing) skips some steps
        action[..., self.victim] = target if scheduled is None else torch.where(scheduled, target, action[..., self.victim])
        tensordict.set(ACTION_KEY, action)
        return tensordict
