"""A team's defence at execution, as data: which detector watches the team, and whether a flag quarantines.

The detector (:class:`~torchrl_marl_attack.defences.BehaviourDetector`) and its mitigation
(:class:`~torchrl_marl_attack.defences.QuarantineMitigation`) are modules placed after the
(attacked) policy; :class:`Defence` names them so that a grid cell, the evaluation of one
attack and the training of an adversary *against the defended team* all build the same thing
from the same data, checked before any battle:

    >>> from torchrl_marl_attack.defences import Defence
    >>> d = Defence(detector="pretrained:detector_2s3z", quarantine=True)
    >>> d.to_dict()
    {'detector': 'pretrained:detector_2s3z', 'quarantine': True}
    >>> Defence.from_dict(None) is None
    True
    >>> Defence(quarantine=True)
    Traceback (most recent call last):
    ...
    ValueError: quarantine=True needs a detector (detector=<path or pretrained:NAME>) to decide whom to quarantine
    >>> import torchrl_marl_attack as tma
    >>> env = tma.make_env("2s3z", num_envs=2)
    >>> module = d.build(env, threat="perturb")   # the quarantine (a detector of another map is refused)
    >>> type(module).__name__, type(d.build(env, threat="direct")).__name__
    ('QuarantineMitigation', 'BehaviourDetector')

Against direct control the attacker owns the victim's actuator: nothing the team decides can
replace that action, so there the defence only watches (the cell still reports its flags).

What a flag does is an extension point: a *mitigation* is a module built around the detector
(``cls(detector, **options)``) and registered by name with :func:`register_mitigation`; the
quarantine is the shipped one (``quarantine=True`` is ``mitigation="quarantine"``), and
``Defence(detector=..., mitigation="<yours>", mitigation_options={...})`` takes any other:

    >>> from torchrl_marl_attack.defences import MITIGATIONS
    >>> list(MITIGATIONS)
    ['quarantine']
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping

import torch
from tensordict.nn import TensorDictModuleBase, TensorDictSequential

from torchrl_marl_attack.defences.detector import QuarantineMitigation, load_detector
from torchrl_marl_attack.registry import Registry, RegistryNames

__all__ = ["Defence", "defended_policy", "flag_summary", "MITIGATION_REGISTRY", "MITIGATIONS", "register_mitigation"]

#: What a flag does, by name (:func:`register_mitigation`): each entry is a module class built as
#: ``cls(detector, **options)`` and placed after the (attacked) policy instead of the detector.
MITIGATION_REGISTRY = Registry("mitigation")

#: the registered mitigations' names, live
MITIGATIONS = RegistryNames(MITIGATION_REGISTRY)


def register_mitigation(name: str, options: Mapping | None = None, *, overwrite: bool = False):
    """Registers a mitigation module class as ``name`` with its ``options`` (name -> default), as a decorator.

    The class is built as ``cls(detector, **options)`` around the defence's
    :class:`~torchrl_marl_attack.defences.BehaviourDetector`: it must write the detector's entries (call it) and
    may change the agents' actions after a flag, as :class:`~torchrl_marl_attack.defences.QuarantineMitigation`.

        >>> from tensordict.nn import TensorDictModuleBase
        >>> @register_mitigation("watch_only")
        ... class WatchOnly(TensorDictModuleBase):
        ...     def __init__(self, detector):
        ...         super().__init__()
        ...         self.detector, self.in_keys, self.out_keys = detector, detector.in_keys, detector.out_keys
        ...     def forward(self, tensordict):
        ...         return self.detector(tensordict)
        >>> Defence(detector="pretrained:detector_2s3z", mitigation="watch_only").to_dict()["mitigation"]
        'watch_only'
        >>> MITIGATION_REGISTRY.unregister("watch_only")
    """

    def add(cls):
        if not (isinstance(cls, type) and issubclass(cls, TensorDictModuleBase)):
            raise TypeError(f"register_mitigation takes a TensorDictModuleBase subclass, got {cls!r}")
        return MITIGATION_REGISTRY.register(name, cls, options, overwrite=overwrite)

    return add


register_mitigation("quarantine")(QuarantineMitigation)


@dataclass(frozen=True)
class Defence:
    """The defence of a team at execution (module docstring).

    Args:
        detector: the :class:`~torchrl_marl_attack.defences.BehaviourDetector` checkpoint (a path
            or ``"pretrained:NAME"``) that watches every agent; None: no defence.
        quarantine: from the step after an agent is flagged it acts by the monitor's most likely
            action (:class:`~torchrl_marl_attack.defences.QuarantineMitigation`); needs ``detector``.
            The same as ``mitigation="quarantine"``.
        mitigation: what a flag does, a name of :data:`MITIGATIONS` (None: the detector only watches, or
            ``quarantine``); needs ``detector``.
        mitigation_options: the mitigation's options (over its registered defaults).
    """

    detector: str | None = None
    quarantine: bool = False
    mitigation: str | None = None
    mitigation_options: Mapping | None = None

    def __post_init__(self):
        from torchrl_marl_attack.pretrained import PRETRAINED_DETECTORS

        if self.detector is not None and (not isinstance(self.detector, str) or not self.detector.strip()):
            raise ValueError(f"detector must be a checkpoint path or 'pretrained:NAME' with NAME in "
                             f"{sorted(PRETRAINED_DETECTORS)}, got {self.detector!r}")
        if not isinstance(self.quarantine, bool):
            raise ValueError(f"quarantine must be true or false, got {self.quarantine!r}")
        if self.quarantine and self.detector is None:
            raise ValueError("quarantine=True needs a detector (detector=<path or pretrained:NAME>) to decide whom "
                             "to quarantine")
        self._check_mitigation()
        if self.detector is not None and self.detector.startswith("pretrained:"):
            name = self.detector[len("pretrained:"):]
            if name not in PRETRAINED_DETECTORS:
                raise ValueError(f"unknown pretrained detector {name!r} in detector={self.detector!r}; shipped: "
                                 f"{sorted(PRETRAINED_DETECTORS)}")

    def _check_mitigation(self) -> None:
        m = self.mitigation
        if m is not None:
            if not isinstance(m, str) or m not in MITIGATION_REGISTRY:
                raise ValueError(f"unknown mitigation {m!r}; choose one of {list(MITIGATIONS)} (or register one with "
                                 f"register_mitigation)")
            m = m.strip().lower()
            if self.quarantine and m != "quarantine":
                raise ValueError(f"quarantine=True and mitigation={m!r}: a defence has one mitigation")
            if self.detector is None:
                raise ValueError(f"mitigation={m!r} needs a detector (detector=<path or pretrained:NAME>) to decide "
                                 f"whom it applies to")
        options = self.mitigation_options
        if options is not None and not isinstance(options, Mapping):
            raise ValueError(f"mitigation_options must be a dict, got {options!r}")
        if options and m is None:
            raise ValueError(f"mitigation_options {dict(options)} given without a mitigation")
        if options:
            takes = MITIGATION_REGISTRY.options(m)
            unknown = sorted(set(options) - set(takes))
            if unknown:
                raise ValueError(f"mitigation option(s) {unknown} do not apply to mitigation {m!r}; it takes "
                                 f"{sorted(takes)}")
        if m == "quarantine":  # one form of the shipped mitigation, so that signatures stay those of 0.5
            object.__setattr__(self, "quarantine", True)
            object.__setattr__(self, "mitigation", None)
        elif m is not None:
            object.__setattr__(self, "mitigation", m)
        object.__setattr__(self, "mitigation_options", dict(options) if options else None)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> "Defence | None":
        """The defence of ``d`` (keys ``detector``, ``quarantine``); None or an empty dict: no defence."""
        if d is None or (isinstance(d, Mapping) and not any(v not in (None, False) for v in d.values())):
            return None
        if isinstance(d, Defence):
            return d
        if not isinstance(d, Mapping):
            raise ValueError(f"a defence is a dict with keys {[f.name for f in dataclasses.fields(cls)]}, got {d!r}")
        unknown = sorted(set(d) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ValueError(f"unknown defence key(s) {unknown}; valid keys: "
                             f"{[f.name for f in dataclasses.fields(cls)]}")
        return cls(**dict(d))

    def to_dict(self) -> dict:
        """The defence as data; ``mitigation`` (and its options) only where it is not the quarantine, so that a
        shipped defence's dict (and the signature of the cells run behind it) is that of earlier versions."""
        out = {"detector": self.detector, "quarantine": self.quarantine}
        if self.mitigation is not None:
            out["mitigation"] = self.mitigation
            if self.mitigation_options:
                out["mitigation_options"] = dict(self.mitigation_options)
        return out

    def path(self) -> str | None:
        """The detector's file (``pretrained:`` resolved), or None."""
        from torchrl_marl_attack.pretrained import resolve_detector_path

        return None if self.detector is None else resolve_detector_path(self.detector)

    def build(self, env, *, threat: str = "perturb", device=None) -> TensorDictModuleBase:
        """The module that runs after the (attacked) policy in ``env`` (a detector of another map or size is
        refused): the quarantine, or the detector alone where ``threat`` is direct control or no quarantine."""
        device = device or getattr(env, "device", None) or "cpu"
        detector, _ = load_detector(self.path(), env=env, device=device)
        mitigation = "quarantine" if self.quarantine else self.mitigation
        if mitigation is not None and threat != "direct":
            options = {**MITIGATION_REGISTRY.options(mitigation), **(self.mitigation_options or {})}
            return MITIGATION_REGISTRY.get(mitigation)(detector, **options)
        return detector


def defended_policy(policy, defence: Defence | None, env, *, threat: str = "perturb", device=None):
    """``policy`` followed by ``defence``'s module (``policy`` itself where ``defence`` is None)."""
    if defence is None:
        return policy
    return TensorDictSequential(policy, defence.build(env, threat=threat, device=device))


def flag_summary(flags: torch.Tensor, victim: int | None) -> dict:
    """From the per-step flags of every battle [N, T, A] (False after a battle's end): the share of battles
    with any agent flagged (``flagged_rate``) and, given the victim, with the victim flagged."""
    flagged = flags.any(1)  # [N, A]
    out = {"flagged_rate": float(flagged.any(-1).float().mean())}
    if victim is not None:
        out["victim_flagged_rate"] = float(flagged[:, victim].float().mean())
    return out
