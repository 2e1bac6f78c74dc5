"""Build attack policies by name, with clear errors before any battle starts."""

from __future__ import annotations

from tensordict.nn import TensorDictSequential

from torchrl_marl_attack.attacks.crafters import FGSM, JSMA, DynamicJSMA, ItFGSM
from torchrl_marl_attack.attacks.targets import (
    DirectControl,
    LearnedTarget,
    LocalWorstTarget,
    QMixWorstTarget,
    RandomTarget,
    TargetPolicy,
)
from torchrl_marl_attack.modules.qnet import make_team_policy

__all__ = ["TARGET_POLICIES", "CRAFTERS", "make_target_policy", "make_direct_control_policy", "make_crafter"]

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
    return LearnedTarget(adversary.network, victim, n_agents, state_key="state" if adversary.state_dim else None)


def make_direct_control_policy(team, target: TargetPolicy | None) -> TensorDictSequential:
    """The team's greedy policy, then (if ``target``) the victim's action overridden by it."""
    policy = make_team_policy(team.qnet)
    if target is None:
        return policy
    return TensorDictSequential(policy, target, DirectControl(target.victim))


#: Crafter names accepted by :func:`make_crafter` (and the recipes).
CRAFTERS = ("fgsm", "itfgsm", "jsma", "djsma")


def make_crafter(name: str, layout=None, continuous_only: bool = False, theta: float = 0.5,
                 thetas=(0.1, 0.3, 0.5, 0.7, 0.9), epsilon: float = 0.5, step_size: float = 0.05,
                 max_iter: int | None = None, max_l0: int | None = None, max_l1: float | None = None,
                 max_linf: float | None = None, compile: bool = False, on_failure: str = "keep"):
    """The crafter ``name`` with its options; every check before any battle.

    Args:
        name: one of :data:`CRAFTERS`: ``fgsm`` (untargeted, ``epsilon``), ``itfgsm``
            (``epsilon``, ``step_size``), ``jsma`` (fixed ``theta``), ``djsma``
            (increasing ``thetas``).
        layout: the env's :class:`~torchrl_marl_attack.envs.ObservationLayout`, needed
            for ``continuous_only``.
        continuous_only: perturb only the continuous features (the paper's variant).
        max_iter: iteration limit (JSMA family default 20; it-FGSM default from its
            epsilon and step size).
        max_l0, max_l1, max_linf: optional budgets, never exceeded.
        compile: fuse JSMA's pair search with ``torch.compile``.
        on_failure: ``keep`` (send the last attempt where the target was not reached)
            or ``clean`` (send the clean observation there); targeted crafters only.
    """
    name = str(name).lower()
    if name not in CRAFTERS:
        raise ValueError(f"unknown crafter {name!r}; choose one of {list(CRAFTERS)}")
    feature_mask = None
    if continuous_only:
        if layout is None:
            raise ValueError("continuous_only needs the env's observation layout (env.layout)")
        feature_mask = layout.continuous_mask()
    common = dict(feature_mask=feature_mask, max_l0=max_l0, max_l1=max_l1, max_linf=max_linf)
    if name == "fgsm":
        if on_failure != "keep":
            raise ValueError(f"fgsm is untargeted, so on_failure={on_failure!r} has no meaning; "
                             "use on_failure=keep or a targeted crafter (itfgsm, jsma, djsma)")
        return FGSM(epsilon=epsilon, **common)
    common["on_failure"] = on_failure
    if name == "itfgsm":
        return ItFGSM(epsilon=epsilon, step_size=step_size, max_iter=max_iter, **common)
    jsma_iter = 20 if max_iter is None else max_iter
    if name == "jsma":
        return JSMA(theta=theta, max_iter=jsma_iter, compile=compile, **common)
    return DynamicJSMA(thetas=list(thetas), max_iter=jsma_iter, compile=compile, **common)
