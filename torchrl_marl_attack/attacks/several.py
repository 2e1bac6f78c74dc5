"""Several victims at once: each perturbed (or controlled) every step, toward its own target.

Wolfpack-style attackers compromise more than one agent. With ``AttackSpec(victims=[0, 1])``
every victim of the subset gets its own target policy (LW, Random or QMIX Worst per victim,
each reading the team's clean Q-values; OW / OWR: the adversary trained for that victim)
and, for observation attacks, its own crafter call on its own Q-function; the victims are
attacked one after the other within the step, each on its own row of the observations, so
their order does not matter.

:class:`SeveralVictimsAttack` runs the per-victim pairs (target policy, then
:class:`~torchrl_marl_attack.attacks.ObservationAttack`) and writes the ``("attack", ...)``
entries of the step for the subset as a whole, so that
:func:`~torchrl_marl_attack.evaluation.evaluate` and the reports read it like one victim:
``attacked`` (some victim had a choice), ``crafted`` (every attacked victim's crafter
reached its target), ``l0`` / ``l1`` / ``iterations`` / ``queries`` summed over the victims,
``linf`` their maximum; per victim ``("attack", "target_actions")``,
``("attack", "victims_attacked")`` and ``("attack", "clean_actions")`` [B, k].
:class:`SeveralVictimsOutcome` then sets ``success`` (every attacked victim took its
target) and ``misclassified`` (some attacked victim changed its action).
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_marl_attack.attacks.observation import ObservationAttack
from torchrl_marl_attack.attacks.targets import TARGET_KEY, TargetPolicy

__all__ = ["SeveralVictimsAttack", "SeveralVictimsOutcome", "check_victims"]

_SUMMED = ("l0", "l1", "iterations", "queries")


def check_victims(victims, n_agents: int | None = None) -> list[int]:
    """``victims`` as a list of distinct agent indices, or a ValueError naming the bad value.

        >>> check_victims([1, 0], n_agents=5)
        [1, 0]
        >>> check_victims([0, 0])
        Traceback (most recent call last):
        ...
        ValueError: victims [0, 0] lists agent 0 twice; give each attacked agent once
    """
    if isinstance(victims, (str, bytes)) or not isinstance(victims, Sequence) or len(victims) == 0:
        raise ValueError(f"victims must be a non-empty list of agent indices, got {victims!r}")
    out = []
    for v in victims:
        if isinstance(v, bool) or not isinstance(v, int) or v < 0 or (n_agents is not None and v >= n_agents):
            valid = f"0..{n_agents - 1}" if n_agents is not None else "integers >= 0"
            raise ValueError(f"victim {v!r} of victims {list(victims)} is outside the team (valid: {valid})")
        if v in out:
            raise ValueError(f"victims {list(victims)} lists agent {v} twice; give each attacked agent once")
        out.append(v)
    return out


class SeveralVictimsAttack(TensorDictModuleBase):
    """Each victim's target policy and observation attack in turn; the step's entries for the subset."""

    def __init__(self, targets: Sequence[TargetPolicy], attacks: Sequence[ObservationAttack]):
        super().__init__()
        if len(targets) != len(attacks) or not targets:
            raise ValueError("one target policy and one observation attack per victim")
        self.targets = torch.nn.ModuleList(targets)
        self.attacks = torch.nn.ModuleList(attacks)
        self.in_keys = sorted({k for m in (*targets, *attacks) for k in m.in_keys}, key=str)
        self.out_keys = [("attack", k) for k in ("attacked", "crafted", "l0", "l1", "linf", "iterations",
                                                 "target_actions", "victims_attacked", "clean_actions")]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        per: dict[str, list] = {}
        for target, attack in zip(self.targets, self.attacks):
            tensordict = attack(target(tensordict))
            for k in ("attacked", "crafted", "linf", "clean_action", *_SUMMED):
                value = tensordict.get(("attack", k), None)
                if value is not None:
                    per.setdefault(k, []).append(value)
            per.setdefault("target", []).append(tensordict.get(TARGET_KEY))
        attacked = torch.stack(per["attacked"], -1)  # [B, k]
        crafted = torch.stack(per["crafted"], -1)
        tensordict.set(("attack", "attacked"), attacked.any(-1))
        tensordict.set(("attack", "crafted"), attacked.any(-1) & (crafted | ~attacked).all(-1))
        for k in _SUMMED:
            if k in per:
                tensordict.set(("attack", k), torch.stack(per[k], -1).sum(-1))
        tensordict.set(("attack", "linf"), torch.stack(per["linf"], -1).amax(-1))
        tensordict.set(("attack", "target_actions"), torch.stack(per["target"], -1))
        tensordict.set(("attack", "victims_attacked"), attacked)
        tensordict.set(("attack", "clean_actions"), torch.stack(per["clean_action"], -1))
        return tensordict


class SeveralVictimsOutcome(TensorDictModuleBase):
    """After the team has acted: did every attacked victim take its target, did any change its mind?"""

    def __init__(self, victims: Sequence[int], group: str = "agents"):
        super().__init__()
        self.victims = check_victims(list(victims))
        self.action_key = (group, "action")
        self.in_keys = [self.action_key, ("attack", "target_actions"), ("attack", "victims_attacked"),
                        ("attack", "clean_actions")]
        self.out_keys = [("attack", "success"), ("attack", "misclassified")]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        taken = tensordict.get(self.action_key)[:, self.victims]  # [B, k]
        attacked = tensordict.get(("attack", "victims_attacked"))
        hit = taken == tensordict.get(("attack", "target_actions"))
        changed = taken != tensordict.get(("attack", "clean_actions"))
        tensordict.set(("attack", "success"), attacked.any(-1) & (hit | ~attacked).all(-1))
        tensordict.set(("attack", "misclassified"), (attacked & changed).any(-1))
        return tensordict
