"""Names of threat models, normalised in one place.

The issue "Robustness evaluation as a library" grows this module into full attack specs;
today it holds the one thing every entry point must agree on: what a threat-model name
means. ``"ABSENT"``, ``" absent "`` and ``"absent"`` are one threat model; ``None``,
``"null"`` and ``"none"`` are the clean team.

    >>> from torchrl_marl_attack.attacks.spec import threat_model
    >>> threat_model("ABSENT"), threat_model(None), threat_model("null")
    ('absent', 'none', 'none')
    >>> threat_model("poke")
    Traceback (most recent call last):
    ...
    ValueError: unknown attack 'poke'; choose one of ['none', 'absent', 'direct', 'perturb']
"""

from __future__ import annotations

__all__ = ["THREAT_MODELS", "threat_model"]

#: ``none``: the clean team; ``absent``: the victim dead from the start (a diagnostic bound);
#: ``direct``: the victim's action replaced by the target policy's (the attack's upper bound);
#: ``perturb``: the victim's observation perturbed by a crafter toward the target.
THREAT_MODELS = ("none", "absent", "direct", "perturb")


def threat_model(name) -> str:
    """The canonical name of threat model ``name`` (case and surrounding spaces ignored; None is ``"none"``)."""
    key = "none" if name is None else str(name).strip().lower()
    if key == "null":
        key = "none"
    if key not in THREAT_MODELS:
        raise ValueError(f"unknown attack {name!r}; choose one of {list(THREAT_MODELS)}")
    return key
