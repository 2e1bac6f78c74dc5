"""When to attack: a budget of attacked steps per battle (strategically-timed attacks).

The paper's attacker acts at every step. Lin et al. (2017, "Tactics of Adversarial Attack
on Deep Reinforcement Learning Agents") attack only where it matters: where the victim
strongly prefers one action. :class:`AttackTiming` decides, each step and for each battle,
whether the attack (direct control or an observation attack) runs, writing
``("attack", "scheduled")`` [B] bool, which :class:`~torchrl_marl_attack.attacks.DirectControl`
and :class:`~torchrl_marl_attack.attacks.ObservationAttack` obey:

* ``timing="gap"``: attack where the victim's preference gap (max minus min of its clean
  Q-values over its legal actions) is at least ``threshold``;
* ``timing="advantage"``: the every-step adversary's timing. A learned target (OW / OWR) values every
  action of the victim by what it costs the team (its DQN's Q-values, the team return
  negated), "do not attack" included: that is the victim's own action. Attack where the
  adversary's value of its target exceeds its value of the victim's own action by at least
  ``threshold``, i.e. where the adversary expects forcing its target now to matter;
* ``timing="learned"``: an adversary trained under the budget (``train_adversary`` with
  ``timing={fraction: f}``: its actions are the victim's plus "do not attack", its input
  includes what is left of the budget) decides, :class:`BudgetedLearnedTarget`;
* ``timing="random"``: attack with probability ``fraction`` each step (the baseline);

all within the budget: at step ``t`` of a battle (from 0) an attack is allowed only while
the battle's attacked steps stay at most ``fraction * (t + 1)``, so that no battle is ever
attacked on more than that fraction of its steps, however long it lasts (unused budget
carries over to later steps; with a fraction below 1 the first step is never attacked). The counters live in the TensorDict
(``("attack", "timing_steps")``, ``("attack", "timing_attacked")``), carried to the next step
like the team's GRU state and zeroed where a battle starts (``"is_init"``).

    >>> import torch
    >>> from tensordict import TensorDict
    >>> timing = AttackTiming(victim=0, timing="gap", fraction=1.0, threshold=0.5)  # every step allowed
    >>> td = TensorDict({"agents": {"action_value": torch.tensor([[[0.0, 1.0]], [[0.0, 0.1]]]),
    ...                             "action_mask": torch.ones(2, 1, 2, dtype=torch.bool)},
    ...                  "is_init": torch.ones(2, 1, dtype=torch.bool)}, [2])
    >>> timing(td)["attack", "scheduled"].tolist()   # a large gap in battle 0, a small one in battle 1
    [True, False]
"""

from __future__ import annotations

from typing import Mapping

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_marl_attack.attacks.targets import ADVERSARY_VALUE_KEY, TARGET_KEY
from torchrl_marl_attack.registry import Registry, RegistryNames, RegistryOptions

__all__ = ["TIMINGS", "TIMING_OPTIONS", "LEARNED_TIMINGS", "TIMING_REGISTRY", "TimingRule", "register_timing",
           "AttackTiming", "BudgetedLearnedTarget", "BudgetDecision", "budget_features", "budget_action_mask",
           "check_timing_options", "check_learned_budget", "preference_gap", "adversary_advantage", "SCHEDULED_KEY",
           "TIMED_ACTION_KEY", "TIMED_MASK_KEY", "BUDGET_KEY"]

#: The timings by name (:func:`register_timing`): each :class:`TimingRule` subclass declares its ``name`` and
#: ``options`` (None: required), the one source for ``AttackSpec``, :class:`AttackTiming` and the docs.
TIMING_REGISTRY = Registry("timing")

#: ``every``: the paper's attacker (every step); ``gap``: the strategically-timed rule; ``advantage``: the
#: every-step adversary's values decide; ``learned``: an adversary trained under the budget decides;
#: ``random``: their baseline; and any timing registered later (live).
TIMINGS = RegistryNames(TIMING_REGISTRY)

#: each timing's options with their defaults (None: required), read from the registered classes
TIMING_OPTIONS = RegistryOptions(TIMING_REGISTRY)

from torchrl_marl_attack.keys import SCHEDULED_KEY
TIMED_ACTION_KEY, TIMED_MASK_KEY = ("attack", "timed_action"), ("attack", "timed_action_mask")
BUDGET_KEY = ("attack", "budget")
_STEPS, _ATTACKED = ("attack", "timing_steps"), ("attack", "timing_attacked")
BUDGET_STEPS_KEY, BUDGET_ATTACKED_KEY = _STEPS, _ATTACKED


def preference_gap(q: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Max minus min of Q-values ``q`` [..., n] over the legal actions ``mask`` [..., n] (the timed rule's signal)."""
    return q.masked_fill(~mask, -torch.inf).amax(-1) - q.masked_fill(~mask, torch.inf).amin(-1)


def adversary_advantage(adversary_q: torch.Tensor, target: torch.Tensor, own: torch.Tensor) -> torch.Tensor:
    """The adversary's value of its ``target`` minus that of the victim's ``own`` action, [B] (``advantage``'s signal).

    ``adversary_q`` [B, n]: a learned target's Q-values (higher: worse for the team); ``target``,
    ``own`` [B]: action indices. Zero where the victim would take the target anyway.

        >>> adversary_advantage(torch.tensor([[0.0, 2.0, 5.0]]), torch.tensor([2]), torch.tensor([1]))
        tensor([3.])
    """
    return adversary_q.gather(-1, target[..., None]).squeeze(-1) - adversary_q.gather(-1, own[..., None]).squeeze(-1)


def check_timing_options(timing: str, options: Mapping | None) -> dict:
    """``options`` of ``timing``, each checked (a fraction outside (0, 1] is refused; the rule's own checks in
    :meth:`TimingRule.check_options`).

        >>> check_timing_options("random", {"fraction": 0.25})
        {'fraction': 0.25}
        >>> check_timing_options("gap", {"fraction": 1.5, "threshold": 0.1})
        Traceback (most recent call last):
        ...
        ValueError: timing option fraction (the share of each battle's steps attacked) must be in (0, 1], got 1.5
    """
    if timing not in TIMING_REGISTRY:
        raise ValueError(f"unknown timing {timing!r}; choose one of {list(TIMINGS)}")
    options = {k: v for k, v in dict(options or {}).items() if v is not None}
    takes = TIMING_OPTIONS[timing]
    unknown = [k for k in options if k not in takes]
    if unknown:
        raise ValueError(f"timing option(s) {unknown} do not apply to timing {timing!r}; it takes {sorted(takes)}")
    missing = [k for k in takes if k not in options and takes[k] is None]
    if missing:
        raise ValueError(f"timing {timing!r} needs {missing} (timing_options={{...}})")
    if "fraction" in options:
        f = options["fraction"]
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not 0 < f <= 1:
            raise ValueError(f"timing option fraction (the share of each battle's steps attacked) must be in (0, 1], "
                             f"got {f!r}")
    TIMING_REGISTRY.get(timing).check_options(options)
    return options


def register_timing(cls=None, *, overwrite: bool = False):
    """Registers a :class:`TimingRule` subclass under its ``name`` with its ``options`` (None: required; every
    scheduled rule takes ``fraction``, its budget). Use as a decorator; then ``AttackSpec(timing=<name>,
    timing_options={...})``, grids and the recipes take it.

        >>> @register_timing
        ... class EveryOther(TimingRule):
        ...     "Wants every other step of a battle (a toy)."
        ...     name, options = "every_other", {"fraction": None}
        ...     def want(self, tensordict, q, mask, steps):
        ...         return steps % 2 == 0
        >>> "every_other" in TIMINGS
        True
        >>> TIMING_REGISTRY.unregister("every_other")
    """

    def add(c):
        if isinstance(c, type) and issubclass(c, TimingRule) and c.scheduled and "fraction" not in (c.options or {}):
            raise TypeError(f"{c.__name__}: a scheduled timing takes the budget 'fraction' (options={{'fraction': "
                            f"None, ...}})")
        return TIMING_REGISTRY.register_class(c, TimingRule, "register_timing", overwrite=overwrite)

    return add if cls is None else add(cls)


class TimingRule:
    """Which steps of each battle are worth attacking: a timing's one job, an extension point.

    :class:`AttackTiming` runs a rule under the budget (``fraction``, the module docstring): it attacks a step where
    the rule :meth:`want` s it, the budget allows it and the victim has a choice. A subclass declares ``name`` and
    ``options`` (None: required) as class attributes; ``reads`` the keys it reads besides the victim's clean
    Q-values and mask, ``after_target`` whether it must run after the target policy (it reads the target).

    Args:
        victim: the attacked agent.
        seed: seed of its draws (a rule with randomness).
        group: the agents' key.
        **config: its options (checked by :func:`check_timing_options`).
    """

    name: str = ""
    options: dict = {}
    reads: tuple = ()
    after_target = False
    #: False for ``every`` (no schedule) and ``learned`` (the budget-trained adversary decides): the builder's own
    scheduled = True

    def __init__(self, victim: int, seed: int = 0, group: str = "agents", **config):
        self.victim, self.seed, self.group, self.config = victim, seed, group, dict(config)

    @classmethod
    def check_options(cls, options: dict) -> None:
        """Raises ValueError naming a bad value of ``options`` (``fraction`` is checked already)."""

    def want(self, tensordict: TensorDictBase, q: torch.Tensor, mask: torch.Tensor, steps: torch.Tensor) -> torch.Tensor:
        """[B] bool: the steps worth attacking, from the victim's clean Q-values ``q`` [B, n], its legal actions
        ``mask`` [B, n] and each battle's step count ``steps`` [B] (from 0)."""
        raise NotImplementedError


def _check_threshold(timing: str, options: dict, what: str) -> None:
    t = options.get("threshold")
    if t is not None and (isinstance(t, bool) or not isinstance(t, (int, float)) or t < 0):
        raise ValueError(f"timing option threshold ({what}) must be a number >= 0, got {t!r}")


@register_timing
class EveryStep(TimingRule):
    """``every``: the paper's attacker, every step (no schedule)."""

    name, options, scheduled = "every", {}, False


@register_timing
class GapTiming(TimingRule):
    """``gap``: where the victim's preference gap (:func:`preference_gap`) is at least ``threshold``."""

    name, options = "gap", {"fraction": None, "threshold": None}

    @classmethod
    def check_options(cls, options: dict) -> None:
        _check_threshold(cls.name, options, "the victim's Q-value gap")

    def want(self, tensordict, q, mask, steps):
        return preference_gap(q, mask) >= self.config["threshold"]


@register_timing
class AdvantageTiming(TimingRule):
    """``advantage``: where the learned target's value of its target beats that of the victim's own action by at
    least ``threshold`` (:func:`adversary_advantage`); after the target policy (OW / OWR)."""

    name, options = "advantage", {"fraction": None, "threshold": None}
    reads, after_target = (ADVERSARY_VALUE_KEY, TARGET_KEY), True

    @classmethod
    def check_options(cls, options: dict) -> None:
        _check_threshold(cls.name, options, "the adversary's value gain")

    def want(self, tensordict, q, mask, steps):
        adversary_q = tensordict.get(ADVERSARY_VALUE_KEY, None)
        if adversary_q is None:
            raise KeyError(f"timing 'advantage' reads {ADVERSARY_VALUE_KEY}, which a learned target (OW / OWR) "
                           "writes: place AttackTiming after it")
        own = tensordict.get((self.group, "action"))[:, self.victim]
        return adversary_advantage(adversary_q, tensordict.get(TARGET_KEY), own) >= self.config["threshold"]


@register_timing
class LearnedTiming(TimingRule):
    """``learned``: the adversary trained under the budget decides (:class:`BudgetedLearnedTarget`)."""

    name, options, scheduled = "learned", {"fraction": None}, False


@register_timing
class RandomTiming(TimingRule):
    """``random``: each step with probability ``fraction`` (the baseline), from its own seeded generator."""

    name, options = "random", {"fraction": None}

    def want(self, tensordict, q, mask, steps):
        B, device = q.shape[0], q.device
        if getattr(self, "_generator", None) is None or self._generator.device != device:
            self._generator = torch.Generator(device=device)
            self._generator.manual_seed(self.seed)
        return torch.rand(B, generator=self._generator, device=device) < float(self.config["fraction"])


#: the timings that read a learned target's Q-values (``ADVERSARY_VALUE_KEY``), so need OW / OWR; ``learned``
#: needs one trained under the budget (:class:`BudgetedLearnedTarget`)
LEARNED_TIMINGS = ("advantage", "learned")


class AttackTiming(TensorDictModuleBase):
    """Writes ``("attack", "scheduled")``: whether this step of each battle is attacked (module docstring).

    Place it after the team's clean pass (it reads ``("agents", "action_value")``) and, for a rule with
    ``after_target`` (``advantage`` reads the target and the learned target's Q-values), the target policy,
    before the attack.

    Args:
        victim: the attacked agent.
        timing: a scheduled timing of :data:`TIMINGS` (``"gap"``, ``"advantage"``, ``"random"``, or one registered
            with :func:`register_timing`; ``"learned"``: :class:`BudgetedLearnedTarget`).
        fraction: the most of each battle's steps that may be attacked, in (0, 1].
        threshold: ``gap``: the victim's Q-value gap from which a step is worth attacking;
            ``advantage``: the adversary's value gain (see :func:`adversary_advantage`).
        seed: seed of the rule's draws (``random``).
        **options: a registered rule's other options.
    """

    def __init__(self, victim: int, timing: str, fraction: float, threshold: float | None = None, seed: int = 0,
                 group: str = "agents", **options):
        super().__init__()
        cls = TIMING_REGISTRY.get(timing)
        if not cls.scheduled:
            raise ValueError(f"timing {timing!r} has no schedule of its own; AttackTiming takes "
                             f"{[t for t in TIMINGS if TIMING_REGISTRY.get(t).scheduled]}")
        options = {"fraction": fraction, **({"threshold": threshold} if threshold is not None else {}), **options}
        options = check_timing_options(timing, options)
        defaults = {k: v for k, v in cls.options.items() if v is not None}
        self.rule = cls(victim, seed=seed, group=group, **{**defaults, **options})
        self.victim, self.timing, self.fraction, self.threshold, self.seed = victim, timing, float(fraction), threshold, seed
        self.value_key, self.mask_key = (group, "action_value"), (group, "action_mask")
        self.in_keys = [self.value_key, self.mask_key, "is_init", _STEPS, _ATTACKED, *cls.reads]
        if cls.after_target:
            self.in_keys.append((group, "action"))
        self.out_keys = [SCHEDULED_KEY, ("next", *_STEPS), ("next", *_ATTACKED)]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        q = tensordict.get(self.value_key)[:, self.victim]
        B, device = q.shape[0], q.device
        mask = tensordict.get(self.mask_key, None)
        mask = torch.ones_like(q, dtype=torch.bool) if mask is None else mask[:, self.victim]
        steps, attacked = budget_counters(tensordict, B, device)
        allowed = budget_allows(steps, attacked, self.fraction)
        choice = mask.sum(-1) > 1  # a dead victim (no-op only) is never worth a step of budget
        scheduled = allowed & self.rule.want(tensordict, q, mask, steps) & choice
        tensordict.set(SCHEDULED_KEY, scheduled)
        tensordict.set(("next", *_STEPS), steps + 1)
        tensordict.set(("next", *_ATTACKED), attacked + scheduled.long())
        return tensordict


def budget_counters(tensordict: TensorDictBase, batch: int, device) -> tuple[torch.Tensor, torch.Tensor]:
    """This step's (steps so far, steps attacked so far) per battle [B] long, zeroed where a battle starts."""
    steps = tensordict.get(_STEPS, None)
    attacked = tensordict.get(_ATTACKED, None)
    steps = torch.zeros(batch, dtype=torch.long, device=device) if steps is None else steps
    attacked = torch.zeros(batch, dtype=torch.long, device=device) if attacked is None else attacked
    is_init = tensordict.get("is_init", None)
    if is_init is not None:  # a new battle: a fresh budget
        new = is_init.reshape(batch)
        steps, attacked = steps.masked_fill(new, 0), attacked.masked_fill(new, 0)
    return steps, attacked


def budget_allows(steps: torch.Tensor, attacked: torch.Tensor, fraction: float) -> torch.Tensor:
    """Whether attacking at this step keeps the battle within ``fraction`` of its steps so far, [B] bool."""
    return (attacked + 1).double() <= fraction * (steps + 1).double() + 1e-9


def budget_features(steps: torch.Tensor, attacked: torch.Tensor, fraction: float, episode_limit: int) -> torch.Tensor:
    """What a budget-trained adversary reads of its budget, [B, 2]: attacks it may still make now, time elapsed.

    ``fraction * (t + 1) - attacked`` (>= 1: it may attack at step ``t``) over ``fraction * episode_limit``,
    and ``t / episode_limit``.
    """
    allowance = (fraction * (steps + 1).double() - attacked.double()) / (fraction * episode_limit)
    return torch.stack([allowance, steps.double() / episode_limit], -1).float()


def budget_action_mask(victim_mask: torch.Tensor, steps: torch.Tensor, attacked: torch.Tensor,
                       fraction: float) -> torch.Tensor:
    """The budget-trained adversary's legal actions [B, n + 1]: the victim's legal ones where the budget allows an
    attack and the victim has a choice, and always the last, "do not attack"."""
    attack = budget_allows(steps, attacked, fraction) & (victim_mask.sum(-1) > 1)
    no_attack = torch.ones_like(victim_mask[..., :1])
    return torch.cat([victim_mask & attack[..., None], no_attack], -1)


def check_learned_budget(trained: float | None, fraction: float, adversary: str) -> None:
    """Refuses ``timing="learned"`` with ``fraction`` for an adversary trained under another budget (``trained``,
    None: trained to act at every step)."""
    if trained is None or abs(trained - fraction) > 1e-9:
        raise ValueError(f"timing 'learned' with fraction {fraction} needs an adversary trained under that budget "
                         f"(recipes/train_adversary.py 'timing={{fraction: {fraction}}}'); adversary {adversary} was "
                         f"trained " + ("to act at every step" if trained is None else f"under fraction {trained}"))


class BudgetedLearnedTarget(TensorDictModuleBase):
    """A learned adversary trained under a step budget: it chooses the victim's action or "do not attack".

    The learned timing proper (``timing="learned"``): the adversary's network (trained by
    ``train_adversary`` with ``timing={fraction: f}``) reads the victim's observation (and the
    state), then :func:`budget_features`, and has one Q-value per victim action plus a last one,
    "do not attack". Legal: :func:`budget_action_mask`. Writes ``("attack", "timed_action")``
    (the greedy legal choice in ``0..n``) and its mask ``("attack", "timed_action_mask")`` (what an
    exploration module reads in training), :data:`ADVERSARY_VALUE_KEY` (its values of the victim's
    actions), and the budget's input. :class:`BudgetDecision` after it turns the choice into the
    target and ``("attack", "scheduled")``.

    Args:
        adversary: the network ``[*B, obs (+ state) + 2] -> [*B, n_actions + 1]``.
        victim, fraction: the attacked agent, the most of each battle's steps attacked.
        episode_limit: the battle's step limit (the budget's time scale).
        state_key: the global state's key when the adversary reads it.
    """

    def __init__(self, adversary: torch.nn.Module, victim: int, fraction: float, episode_limit: int,
                 state_key=None, group: str = "agents"):
        super().__init__()
        check_timing_options("learned", {"fraction": fraction})
        self.adversary, self.victim, self.fraction = adversary, int(victim), float(fraction)
        self.episode_limit, self.state_key = int(episode_limit), state_key
        self.obs_key, self.mask_key = (group, "observation"), (group, "action_mask")
        self.in_keys = [self.obs_key, self.mask_key, "is_init", _STEPS, _ATTACKED] + ([state_key] if state_key else [])
        self.out_keys = [TIMED_ACTION_KEY, TIMED_MASK_KEY, ADVERSARY_VALUE_KEY, BUDGET_KEY, _STEPS, _ATTACKED]

    def adversary_input(self, tensordict: TensorDictBase, budget: torch.Tensor) -> torch.Tensor:
        parts = [tensordict.get(self.obs_key)[..., self.victim, :]]
        if self.state_key is not None:
            parts.append(tensordict.get(self.state_key))
        return torch.cat(parts + [budget], dim=-1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        victim_mask = tensordict.get(self.mask_key)[:, self.victim]
        B = victim_mask.shape[0]
        steps, attacked = budget_counters(tensordict, B, victim_mask.device)
        budget = budget_features(steps, attacked, self.fraction, self.episode_limit)
        legal = budget_action_mask(victim_mask, steps, attacked, self.fraction)
        q = self.adversary(self.adversary_input(tensordict, budget))
        tensordict.set(TIMED_ACTION_KEY, q.masked_fill(~legal, -torch.inf).argmax(-1))
        tensordict.set(TIMED_MASK_KEY, legal)
        tensordict.set(ADVERSARY_VALUE_KEY, q[..., :-1].detach())
        tensordict.set(BUDGET_KEY, budget)
        tensordict.set(_STEPS, steps)  # this step's counters (zeroed where a battle starts), for BudgetDecision
        tensordict.set(_ATTACKED, attacked)
        return tensordict


class BudgetDecision(TensorDictModuleBase):
    """Turns a :class:`BudgetedLearnedTarget`'s choice (maybe explored) into the attack of this step.

    A choice below ``n_actions`` is the target (``("attack", "target_action")``) and the step is
    attacked (``("attack", "scheduled")``); the last is "do not attack" (the target is then the
    victim's own action, nothing is attacked). Writes the next step's budget counters.
    """

    def __init__(self, victim: int, n_actions: int, group: str = "agents"):
        super().__init__()
        self.victim, self.n_actions = int(victim), int(n_actions)
        self.action_key = (group, "action")
        self.in_keys = [TIMED_ACTION_KEY, self.action_key, _STEPS, _ATTACKED]
        self.out_keys = [TARGET_KEY, SCHEDULED_KEY, ("next", *_STEPS), ("next", *_ATTACKED)]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        choice = tensordict.get(TIMED_ACTION_KEY)
        scheduled = choice < self.n_actions
        own = tensordict.get(self.action_key)[:, self.victim]
        tensordict.set(TARGET_KEY, torch.where(scheduled, choice, own))
        tensordict.set(SCHEDULED_KEY, scheduled)
        tensordict.set(("next", *_STEPS), tensordict.get(_STEPS) + 1)
        tensordict.set(("next", *_ATTACKED), tensordict.get(_ATTACKED) + scheduled.long())
        return tensordict
