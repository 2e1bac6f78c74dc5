"""Build attack policies by name, with clear errors before any battle starts."""

from __future__ import annotations

from tensordict.nn import TensorDictSequential

from torchrl_marl_attack.attacks.targets import (
    DirectControl,
    LearnedTarget,
    LocalWorstTarget,
    QMixWorstTarget,
    RandomTarget,
    TargetPolicy,
)
from torchrl_marl_attack.modules.qnet import make_team_policy

__all__ = ["TARGET_POLICIES", "make_target_policy", "make_direct_control_policy"]

#: Target-policy names accepted by :func:`make_target_policy` (and the recipes).
TARGET_POLICIES = ("random", "lw", "qmix_worst", "ow", "owr")


def make_target_policy(name: str, team, victim: int, n_agents: int, adversary=None, seed: int | None = None) -> TargetPolicy:
    """The target policy ``name`` for ``victim`` of ``team``.

    Args:
        name: one of :data:`TARGET_POLICIES`.
        team: a :class:`~torchrl_marl_attack.pretrained.Team` (its mixer serves QMIX Worst).
        victim: the attacked agent's index.
        n_agents: the team size (a victim outside it is refused).
        adversary: for ``"ow"`` / ``"owr"``, an
            :class:`~torchrl_marl_attack.pretrained.Adversary` (its network is used).
        seed: seed of the random target.
    """
    name = str(name).lower()
    if name not in TARGET_POLICIES:
        raise ValueError(f"unknown target policy {name!r}; choose one of {list(TARGET_POLICIES)}")
    if name == "random":
        return RandomTarget(victim, n_agents, seed=seed)
    if name == "lw":
        return LocalWorstTarget(victim, n_agents)
    if name == "qmix_worst":
        return QMixWorstTarget(team.mixer, victim, n_agents)
    if adversary is None:
        raise ValueError(f"target policy {name!r} needs a trained adversary checkpoint")
    if adversary.victim != victim:
        raise ValueError(f"the {name} adversary was trained for victim {adversary.victim}, not victim {victim}")
    return LearnedTarget(adversary.network, victim, n_agents)


def make_direct_control_policy(team, target: TargetPolicy | None) -> TensorDictSequential:
    """The team's greedy policy, then (if ``target``) the victim's action overridden by it."""
    policy = make_team_policy(team.qnet)
    if target is None:
        return policy
    return TensorDictSequential(policy, target, DirectControl(target.victim))
