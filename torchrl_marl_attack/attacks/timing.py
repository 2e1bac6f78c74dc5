"""When to attack: a budget of attacked steps per battle (strategically-timed attacks).

The paper's attacker acts at every step. Lin et al. (2017, "Tactics of Adversarial Attack
on Deep Reinforcement Learning Agents") attack only where it matters: where the victim
strongly prefers one action. :class:`AttackTiming` decides, each step and for each battle,
whether the attack (direct control or an observation attack) runs, writing
``("attack", "scheduled")`` [B] bool, which :class:`~torchrl_marl_attack.attacks.DirectControl`
and :class:`~torchrl_marl_attack.attacks.ObservationAttack` obey:

* ``timing="gap"``: attack where the victim's preference gap (max minus min of its clean
  Q-values over its legal actions) is at least ``threshold``;
* ``timing="random"``: attack with probability ``fraction`` each step (the baseline);

both within the budget: at step ``t`` of a battle (from 0) an attack is allowed only while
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

__all__ = ["TIMINGS", "TIMING_OPTIONS", "AttackTiming", "check_timing_options", "preference_gap", "SCHEDULED_KEY"]

#: ``every``: the paper's attacker (every step); ``gap``: the strategically-timed rule; ``random``: its baseline.
TIMINGS = ("every", "gap", "random")

#: each timing's options with their defaults (None: required)
TIMING_OPTIONS = {"every": {}, "gap": {"fraction": None, "threshold": None}, "random": {"fraction": None}}

SCHEDULED_KEY = ("attack", "scheduled")
_STEPS, _ATTACKED = ("attack", "timing_steps"), ("attack", "timing_attacked")


def preference_gap(q: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Max minus min of Q-values ``q`` [..., n] over the legal actions ``mask`` [..., n] (the timed rule's signal)."""
    return q.masked_fill(~mask, -torch.inf).amax(-1) - q.masked_fill(~mask, torch.inf).amin(-1)


def check_timing_options(timing: str, options: Mapping | None) -> dict:
    """``options`` of ``timing``, each checked (a fraction outside (0, 1] is refused).

        >>> check_timing_options("random", {"fraction": 0.25})
        {'fraction': 0.25}
        >>> check_timing_options("gap", {"fraction": 1.5, "threshold": 0.1})
        Traceback (most recent call last):
        ...
        ValueError: timing option fraction (the share of each battle's steps attacked) must be in (0, 1], got 1.5
    """
    if timing not in TIMINGS:
        raise ValueError(f"unknown timing {timing!r}; choose one of {list(TIMINGS)}")
    options = {k: v for k, v in dict(options or {}).items() if v is not None}
    takes = TIMING_OPTIONS[timing]
    unknown = [k for k in options if k not in takes]
    if unknown:
        raise ValueError(f"timing option(s) {unknown} do not apply to timing {timing!r}; it takes {sorted(takes)}")
    missing = [k for k in takes if k not in options]
    if missing:
        raise ValueError(f"timing {timing!r} needs {missing} (timing_options={{...}})")
    if "fraction" in options:
        f = options["fraction"]
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not 0 < f <= 1:
            raise ValueError(f"timing option fraction (the share of each battle's steps attacked) must be in (0, 1], "
                             f"got {f!r}")
    if "threshold" in options:
        t = options["threshold"]
        if isinstance(t, bool) or not isinstance(t, (int, float)) or t < 0:
            raise ValueError(f"timing option threshold (the victim's Q-value gap) must be a number >= 0, got {t!r}")
    return options


class AttackTiming(TensorDictModuleBase):
    """Writes ``("attack", "scheduled")``: whether this step of each battle is attacked (module docstring).

    Place it after the team's clean pass (it reads ``("agents", "action_value")``) and before
    the attack.

    Args:
        victim: the attacked agent.
        timing: ``"gap"`` or ``"random"``.
        fraction: the most of each battle's steps that may be attacked, in (0, 1].
        threshold: ``gap`` only: the victim's Q-value gap from which a step is worth attacking.
        seed: ``random`` only: seed of its draws.
    """

    def __init__(self, victim: int, timing: str, fraction: float, threshold: float | None = None, seed: int = 0,
                 group: str = "agents"):
        super().__init__()
        check_timing_options(timing, {"fraction": fraction, **({"threshold": threshold} if timing == "gap" else {})})
        self.victim, self.timing, self.fraction, self.threshold, self.seed = victim, timing, float(fraction), threshold, seed
        self.value_key, self.mask_key = (group, "action_value"), (group, "action_mask")
        self.in_keys = [self.value_key, self.mask_key, "is_init", _STEPS, _ATTACKED]
        self.out_keys = [SCHEDULED_KEY, ("next", *_STEPS), ("next", *_ATTACKED)]
        self._generator = None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        q = tensordict.get(self.value_key)[:, self.victim]
        B, device = q.shape[0], q.device
        mask = tensordict.get(self.mask_key, None)
        mask = torch.ones_like(q, dtype=torch.bool) if mask is None else mask[:, self.victim]
        steps = tensordict.get(_STEPS, None)
        attacked = tensordict.get(_ATTACKED, None)
        steps = torch.zeros(B, dtype=torch.long, device=device) if steps is None else steps
        attacked = torch.zeros(B, dtype=torch.long, device=device) if attacked is None else attacked
        is_init = tensordict.get("is_init", None)
        if is_init is not None:  # a new battle: a fresh budget
            new = is_init.reshape(B)
            steps, attacked = steps.masked_fill(new, 0), attacked.masked_fill(new, 0)
        allowed = (attacked + 1).double() <= self.fraction * (steps + 1).double() + 1e-9
        choice = mask.sum(-1) > 1  # a dead victim (no-op only) is never worth a step of budget
        if self.timing == "gap":
            want = preference_gap(q, mask) >= self.threshold
        else:
            if self._generator is None or self._generator.device != device:
                self._generator = torch.Generator(device=device)
                self._generator.manual_seed(self.seed)
            want = torch.rand(B, generator=self._generator, device=device) < self.fraction
        scheduled = allowed & want & choice
        tensordict.set(SCHEDULED_KEY, scheduled)
        tensordict.set(("next", *_STEPS), steps + 1)
        tensordict.set(("next", *_ATTACKED), attacked + scheduled.long())
        return tensordict
