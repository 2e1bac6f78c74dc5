"""One attack as data: :class:`AttackSpec`, checked when it is made.

Every entry point must agree on what an attack's names mean: ``"ABSENT"``,
``" absent "`` and ``"absent"`` are one threat model; ``None``, ``"null"`` and
``"none"`` are the clean team.

    >>> from torchrl_marl_attack.attacks.spec import threat_model
    >>> threat_model("ABSENT"), threat_model(None), threat_model("null")
    ('absent', 'none', 'none')
    >>> threat_model("poke")
    Traceback (most recent call last):
    ...
    ValueError: unknown attack 'poke'; choose one of ['none', 'absent', 'direct', 'perturb']

An :class:`AttackSpec` names the threat model, the target policy, the adversary, the
crafter and its options, the victim and the seed, each checked (and its name
normalised) when the spec is made, so that a grid of attacks can be data (``to_dict`` /
``from_dict``) refused as a whole before a single battle;
:func:`~torchrl_marl_attack.attacks.build.build_attack_policy` turns one into the
attacked policy.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from typing import Any, Mapping

from torchrl_marl_attack.attacks.access import ACCESS, check_access_options
from torchrl_marl_attack.attacks.several import check_victims
from torchrl_marl_attack.attacks.timing import LEARNED_TIMINGS, TIMINGS, check_timing_options
from torchrl_marl_attack.attacks.factory import CRAFTERS, TARGET_POLICIES, check_crafter_options
from torchrl_marl_attack.pretrained import PRETRAINED, PRETRAINED_ADVERSARIES
from torchrl_marl_attack.seeding import check_seed

__all__ = ["THREAT_MODELS", "threat_model", "AttackSpec", "check_victim", "LEARNED_TARGETS", "PRETRAINED_PREFIX",
           "AWARE_OPTIONS"]

#: ``none``: the clean team; ``absent``: the victim dead from the start (a diagnostic bound);
#: ``direct``: the victim's action replaced by the target policy's (the attack's upper bound);
#: ``perturb``: the victim's observation perturbed by a crafter toward the target.
THREAT_MODELS = ("none", "absent", "direct", "perturb")

#: The target policies that read a trained adversary (an :class:`~torchrl_marl_attack.pretrained.Adversary`).
LEARNED_TARGETS = ("ow", "owr")

#: ``adversary="pretrained:NAME"`` names a shipped adversary (a key of ``PRETRAINED_ADVERSARIES``).
PRETRAINED_PREFIX = "pretrained:"


def threat_model(name) -> str:
    """The canonical name of threat model ``name`` (case and surrounding spaces ignored; None is ``"none"``)."""
    key = "none" if name is None else str(name).strip().lower()
    if key == "null":
        key = "none"
    if key not in THREAT_MODELS:
        raise ValueError(f"unknown attack {name!r}; choose one of {list(THREAT_MODELS)}")
    return key


def check_victim(victim, n_agents: int | None = None) -> int:
    """``victim`` as an agent index (of a team of ``n_agents`` when given), or a ValueError naming the valid ones."""
    if (isinstance(victim, bool) or not isinstance(victim, int) or victim < 0
            or (n_agents is not None and victim >= n_agents)):
        if n_agents is None:
            raise ValueError(f"victim {victim!r} is outside the team (valid: an agent index, an integer >= 0)")
        raise ValueError(f"victim {victim!r} is outside the team of {n_agents} agents (valid: 0..{n_agents - 1})")
    return victim


def _name(value, valid, what: str) -> str | None:
    """``value`` normalised (case, surrounding spaces; None stays None), or a ValueError listing ``valid``."""
    if value is None:
        return None
    key = str(value).strip().lower()
    if key not in valid:
        raise ValueError(f"unknown {what} {value!r}; choose one of {list(valid)}")
    return key


def _options(value, what: str) -> dict:
    """An options field as a dict (None: no options), or a ValueError naming it."""
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ValueError(f"{what} must be a dict of option: value, got {value!r}")
    return dict(value)


def _plain(value):
    """Option values as plain data: tuples become lists (so a spec equals its JSON round trip)."""
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


#: fields left out of :meth:`AttackSpec.to_dict` at their default (they came after 0.5's cell signatures)
_LATER_FIELDS = {"access": "white_box", "access_options": {}, "timing": "every", "timing_options": {}, "victims": None,
                 "aware": None}

#: the options of the detector-aware attacker (``AttackSpec.aware``)
AWARE_OPTIONS = ("kappa", "margin")


@dataclass(frozen=True, repr=False)
class AttackSpec:
    """One attack: a threat model and everything it needs, checked when it is made.

    Args:
        threat: one of :data:`THREAT_MODELS` (``"none"``, ``"absent"``, ``"direct"``,
            ``"perturb"``; normalised by :func:`threat_model`: case and spaces ignored,
            None and ``"null"`` are ``"none"``).
        target: the target policy, one of
            :data:`~torchrl_marl_attack.attacks.TARGET_POLICIES` (``random``, ``lw``,
            ``qmix_worst``, ``ow``, ``owr``); needed by ``direct`` and ``perturb``,
            refused by the others.
        adversary: for ``ow`` / ``owr`` only: a ``.safetensors`` path or
            ``"pretrained:NAME"`` (NAME a shipped adversary). None: the shipped
            ``pretrained:<target>_<map>`` of the env's map, resolved when the policy
            is built (refused there if there is none for the map).
        crafter: for ``perturb`` only (and needed by it): one of
            :data:`~torchrl_marl_attack.attacks.CRAFTERS`.
        crafter_options: the crafter's options, checked by ``make_crafter``'s own rules
            (:func:`~torchrl_marl_attack.attacks.factory.check_crafter_options`: names
            against :data:`~torchrl_marl_attack.attacks.CRAFTER_OPTIONS`, values by the
            crafter's constructor); a None value means the default and is dropped. Set
            options without a crafter are refused.
        victim: the attacked agent's index, an integer >= 0 (checked against the team
            size when the policy is built).
        seed: seed of the ``random`` target policy (an integer).
        access: what the crafter reads of the victim (``perturb`` only), one of
            :data:`~torchrl_marl_attack.attacks.access.ACCESS`: ``white_box`` (default, the
            victim's network and gradient), ``queries`` (its Q-values only, gradients
            estimated by finite differences, queries counted) or ``transfer`` (a surrogate
            team's network; the result is sent to the real victim).
        access_options: the access's options
            (:data:`~torchrl_marl_attack.attacks.access.ACCESS_OPTIONS`), e.g.
            ``{"estimator": "zoo", "max_queries": 200}`` or ``{"surrogate": "pretrained:NAME"}``.
        timing: when the attack runs (``direct`` and ``perturb``), one of
            :data:`~torchrl_marl_attack.attacks.timing.TIMINGS`: ``every`` step (default),
            ``gap`` (where the victim's Q-value gap is at least ``threshold``), ``advantage``
            (OW / OWR only: where the adversary values its target above the victim's own action
            by at least ``threshold``), ``learned`` (an OW / OWR ``adversary`` trained under
            this budget decides, "do not attack" among its actions) or ``random``, each on at
            most ``fraction`` of each battle's steps.
        timing_options: ``{"fraction": f, "threshold": t}`` (``gap``, ``advantage``) or ``{"fraction": f}``
            (``learned``, ``random``).
        victims: several attacked agents at once (``direct`` and ``perturb``), distinct indices
            that include ``victim`` (the cell's key); each gets its own target policy (OW / OWR:
            the adversary shipped for it, or with ``adversary`` a *joint* adversary trained for
            exactly these victims, ``recipes/train_adversary.py victims=[...]``, which picks the
            subset's joint target) and crafter call
            (:mod:`~torchrl_marl_attack.attacks.several`). None (or one agent): ``victim`` alone.
        aware: the attacker knows the defended team's detector (a dict of
            :class:`~torchrl_marl_attack.defences.DetectorAwareTarget`'s options, ``{}`` for its
            defaults, ``{"margin": m}`` or ``{"kappa": k}``): the target is restricted to actions
            the detector would not flag. One white-box victim, every step; the policy is built with
            the defence's detector (``build_attack_policy(..., detector=...)``). None: unaware.

    Every refusal is a ValueError that names the bad value and the valid ones. The
    spec is plain data: :meth:`to_dict` gives a JSON/YAML-able dict and
    :meth:`from_dict` makes a spec from one (refusing unknown keys).

    Example:
        >>> from torchrl_marl_attack.attacks import AttackSpec
        >>> spec = AttackSpec("Perturb", target="LW", crafter="jsma", crafter_options={"theta": 0.9, "max_l0": None})
        >>> spec
        AttackSpec(threat='perturb', target='lw', adversary=None, crafter='jsma', crafter_options={'theta': 0.9}, victim=0, seed=0)
        >>> spec.to_dict()
        {'threat': 'perturb', 'target': 'lw', 'adversary': None, 'crafter': 'jsma', 'crafter_options': {'theta': 0.9}, 'victim': 0, 'seed': 0}
        >>> AttackSpec.from_dict(spec.to_dict()) == spec
        True
        >>> AttackSpec("direct", target="lw", adversary="pretrained:ow_2s3z")
        Traceback (most recent call last):
        ...
        ValueError: adversary 'pretrained:ow_2s3z' is for a learned target policy (one of ['ow', 'owr']), not target 'lw'
    """

    threat: str = "none"
    target: str | None = None
    adversary: str | None = None
    crafter: str | None = None
    crafter_options: dict = field(default_factory=dict)
    victim: int = 0
    seed: int = 0
    access: str = "white_box"
    access_options: dict = field(default_factory=dict)
    timing: str = "every"
    timing_options: dict = field(default_factory=dict)
    victims: list | None = None
    aware: dict | None = None

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Checks every field (and normalises the names once); called when the spec is made."""
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731 (frozen)
        threat = threat_model(self.threat)
        target = _name(self.target, TARGET_POLICIES, "target policy")
        crafter = _name(self.crafter, CRAFTERS, "crafter")
        set_("threat", threat)
        set_("target", target)
        set_("crafter", crafter)
        if threat in ("direct", "perturb") and target is None:
            raise ValueError(f"threat model {threat!r} needs target=<one of {list(TARGET_POLICIES)}>")
        if threat not in ("direct", "perturb") and target is not None:
            raise ValueError(f"target {target!r} given for threat model {threat!r}; a target policy needs "
                             f"threat model 'direct' or 'perturb'")
        if threat == "perturb" and crafter is None:
            raise ValueError(f"threat model 'perturb' needs crafter=<one of {list(CRAFTERS)}>")
        if threat != "perturb" and crafter is not None:
            raise ValueError(f"crafter {crafter!r} given for threat model {threat!r}; a crafter needs "
                             f"threat model 'perturb'")
        options = _options(self.crafter_options, "crafter_options")
        check_crafter_options(crafter, options)
        set_("crafter_options", {k: _plain(v) for k, v in options.items() if v is not None})
        set_("adversary", self._checked_adversary(target))
        access = _name(self.access if self.access is not None else "white_box", ACCESS, "access")
        set_("access", access)
        if access != "white_box" and threat != "perturb":
            raise ValueError(f"access {access!r} is how a crafter reads the victim; it needs threat model 'perturb', "
                             f"not {threat!r}")
        access_options = _options(self.access_options, "access_options")
        check_access_options(access, access_options)
        if access == "transfer":
            self._check_surrogate(access_options.get("surrogate"))
        set_("access_options", {k: _plain(v) for k, v in access_options.items() if v is not None})
        timing = _name(self.timing if self.timing is not None else "every", TIMINGS, "timing")
        set_("timing", timing)
        if timing != "every" and threat not in ("direct", "perturb"):
            raise ValueError(f"timing {timing!r} decides when an attack runs; threat model {threat!r} has none "
                             f"(use 'direct' or 'perturb')")
        set_("timing_options", check_timing_options(timing, _options(self.timing_options, "timing_options")))
        if timing in LEARNED_TIMINGS and (self.target not in LEARNED_TARGETS or len(self.victims or [self.victim]) > 1):
            raise ValueError(f"timing {timing!r} is the learned adversary's own: it needs target 'ow' or 'owr' "
                             f"(valid: {list(LEARNED_TARGETS)}) and one victim; this spec has target {self.target!r}, "
                             f"victims {self.victims or [self.victim]}")
        if timing == "learned" and access == "transfer":
            raise ValueError("timing 'learned' reads the budget-trained adversary's choice; with access 'transfer' "
                             "use timing 'advantage', 'gap' or 'random'")
        if self.victims is not None:
            victims = check_victims(self.victims)
            if threat not in ("direct", "perturb"):
                raise ValueError(f"victims {victims} given for threat model {threat!r}; several victims need 'direct' "
                                 f"or 'perturb'")
            if self.victim not in victims:
                raise ValueError(f"victim {self.victim} (the cell's key) is not one of victims {victims}; set "
                                 f"victim={victims[0]}")
            set_("victims", victims if len(victims) > 1 else None)  # one victim is the plain spec
        if self.aware is not None:
            aware = _options(self.aware, "aware")
            unknown = sorted(set(aware) - set(AWARE_OPTIONS))
            if unknown:
                raise ValueError(f"aware: unknown option(s) {unknown}; valid: {list(AWARE_OPTIONS)}")
            for k, v in aware.items():
                if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0
                                      or (k == "margin" and v >= 1)):
                    raise ValueError(f"aware option {k} must be a number " + ("in [0, 1)" if k == "margin" else ">= 0")
                                     + f", got {v!r}")
            if threat not in ("direct", "perturb") or access != "white_box" or self.victims is not None \
                    or timing != "every":
                raise ValueError(f"aware: the detector-aware attacker wraps a one-victim, every-step, white-box direct "
                                 f"or perturb attack; this spec is threat {threat!r}, access {access!r}, timing "
                                 f"{timing!r}, victims {self.victims}")
            set_("aware", {k: v for k, v in aware.items() if v is not None})
        set_("victim", check_victim(self.victim))
        set_("seed", check_seed(self.seed))

    @staticmethod
    def _check_surrogate(surrogate) -> None:
        if isinstance(surrogate, str) and surrogate.startswith(PRETRAINED_PREFIX):
            name = surrogate[len(PRETRAINED_PREFIX):]
            if name not in PRETRAINED:
                raise ValueError(f"unknown pretrained team {name!r} in surrogate={surrogate!r}; shipped: "
                                 f"{sorted(PRETRAINED)}")

    def _checked_adversary(self, target: str | None) -> str | None:
        adversary = self.adversary
        if adversary is None:
            return None
        if isinstance(adversary, os.PathLike):
            adversary = os.fspath(adversary)
        if not isinstance(adversary, str) or not adversary.strip():
            raise ValueError(f"adversary must be a checkpoint path or 'pretrained:NAME' with NAME in "
                             f"{sorted(PRETRAINED_ADVERSARIES)}, got {self.adversary!r}")
        if target not in LEARNED_TARGETS:
            raise ValueError(f"adversary {adversary!r} is for a learned target policy (one of "
                             f"{list(LEARNED_TARGETS)}), not target {target!r}")
        if adversary.startswith(PRETRAINED_PREFIX):
            name = adversary[len(PRETRAINED_PREFIX):]
            if name not in PRETRAINED_ADVERSARIES:
                raise ValueError(f"unknown pretrained adversary {name!r} in adversary={adversary!r}; shipped: "
                                 f"{sorted(PRETRAINED_ADVERSARIES)}")
        return adversary

    def __repr__(self):  # the later fields only where set, as in to_dict
        fields = ", ".join(f"{k}={v!r}" for k, v in self.to_dict().items())
        return f"AttackSpec({fields})"

    def __hash__(self):  # a grid can dedupe its specs; the options dict is hashed as sorted pairs
        def frozen(v):
            return tuple(frozen(x) for x in v) if isinstance(v, list) else v

        return hash((self.threat, self.target, self.adversary, self.crafter,
                     tuple(sorted((k, frozen(v)) for k, v in self.crafter_options.items())), self.victim, self.seed,
                     self.access, tuple(sorted((k, frozen(v)) for k, v in self.access_options.items())),
                     self.timing, tuple(sorted(self.timing_options.items())),
                     None if self.victims is None else tuple(self.victims),
                     None if self.aware is None else tuple(sorted(self.aware.items()))))

    # ---------------------------------------------------------------- as data
    def to_dict(self) -> dict[str, Any]:
        """The spec as a plain dict (JSON/YAML-able); :meth:`from_dict` reads it back.

        The threat-model fields added after 0.5 (``access``, ``timing``, their options, ``victims``) appear only where
        they differ from their defaults, so that a white-box cell keeps the signature (and the
        resume) it had before them.
        """
        d = dataclasses.asdict(self)
        for name, default in _LATER_FIELDS.items():
            if d[name] == default:
                del d[name]
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "AttackSpec":
        """The spec of dict ``d`` (keys: :meth:`field_names`; a missing key takes its default; an unknown one is refused)."""
        if not isinstance(d, Mapping):
            raise ValueError(f"an attack spec is a dict with keys {cls.field_names()}, got {d!r}")
        unknown = [k for k in d if k not in cls.field_names()]
        if unknown:
            raise ValueError(f"unknown attack spec key(s) {unknown}; valid keys: {cls.field_names()}")
        return cls(**dict(d))

    @classmethod
    def field_names(cls) -> list[str]:
        """The fields, in order: the keys of :meth:`to_dict` and :meth:`from_dict`."""
        return [f.name for f in dataclasses.fields(cls)]
