"""The shipped checkpoints' manifest (``checkpoints/manifest.json``): what each file is, its names, and the
``pretrained:NAME`` resolution of teams, adversaries and detectors."""

from __future__ import annotations

import json
import os
from importlib import resources




def read_manifest() -> list[dict]:
    """The shipped checkpoints (``checkpoints/manifest.json``): each one's ``name`` (what it is: map, victim(s),
    what it was trained against), older ``aliases``, ``file``, ``kind`` (team | adversary | detector) and a
    ``description``; the loaders and the docs read it.

        >>> next(e for e in read_manifest() if e["name"] == "owr_2s3z_victim3")["aliases"]
        ['owr_2s3z_v3']
    """
    with (resources.files("torchrl_marl_attack") / "checkpoints" / "manifest.json").open() as f:
        data = json.load(f)
    if data.get("format") != "torchrl_marl_attack.manifest/1":
        raise ValueError(f"checkpoints/manifest.json: unsupported format {data.get('format')!r}")
    return data["checkpoints"]


def manifest_markdown() -> str:
    """The docs page of the shipped checkpoints, from the manifest (``docs/reference/checkpoints.md``; a test keeps
    the two equal)."""
    lines = ["# Shipped checkpoints", "",
             "Generated from `torchrl_marl_attack/checkpoints/manifest.json` by "
             "`python -c \"from torchrl_marl_attack.pretrained import manifest_markdown; print(manifest_markdown())\"`. "
             "Load one as `pretrained:NAME` (an older alias works too).", "",
             "| name | kind | map | victim(s) | trained against | what it is | older alias |", "|---|---|---|---|---|---|---|"]
    for e in read_manifest():
        victims = ", ".join(map(str, e.get("victims") or [])) or "-"
        against = e.get("against") or "-"
        if e.get("defence"):
            against += " behind detector_2s3z + quarantine"
        lines.append(f"| `{e['name']}` | {e['kind']} | {e['map']} | {victims} | {against} | {e['description']} | "
                     f"{', '.join(f'`{a}`' for a in e['aliases']) or '-'} |")
    return "\n".join(lines) + "\n"


def _shipped_names(kind: str) -> dict:
    """name or alias -> file of the shipped checkpoints of ``kind``."""
    return {n: e["file"] for e in read_manifest() if e["kind"] == kind for n in [e["name"], *e["aliases"]]}


#: Shipped teams by name (and older alias): ``qmix_2s3z`` (the paper's victim team), ``qmix_2s3z_surrogate`` (a
#: replica for transfer attacks), ``qmix_2s3z_atla`` (adversarially trained; alias ``qmix_2s3z_robust``).
PRETRAINED = _shipped_names("team")


def pretrained_path(name: str) -> str:
    """File path of a checkpoint shipped inside the package."""
    return _shipped(name, PRETRAINED, "team")


def _shipped(name: str, registry: dict, what: str) -> str:
    """The file of shipped checkpoint ``name`` of ``registry`` (teams or adversaries)."""
    if name not in registry:
        raise KeyError(f"unknown pretrained {what} {name!r}; shipped: {sorted(registry)}")
    path = resources.files("torchrl_marl_attack") / "checkpoints" / registry[name]
    if not path.is_file():
        raise FileNotFoundError(f"pretrained {what} {name!r} is not shipped in this installation ({path})")
    return str(path)


def _resolve(spec: str, shipped, what: str, names) -> str:
    """``"pretrained:NAME"`` -> ``shipped(NAME)``; anything else must be an existing path."""
    spec = str(spec)
    if spec.startswith("pretrained:"):
        return shipped(spec.split(":", 1)[1])
    if not os.path.exists(spec):
        raise FileNotFoundError(f"{what} checkpoint {spec!r} not found; pass a .safetensors path or "
                                f"pretrained:NAME with NAME in {sorted(names)}")
    return spec


def resolve_team_path(spec: str) -> str:
    """``"pretrained:NAME"`` -> the shipped file; anything else must be an existing path."""
    return _resolve(spec, pretrained_path, "team", PRETRAINED)


#: Shipped adversaries by name (and older alias), from the manifest (:func:`read_manifest`): ``<family>_<map>_victim<k>``
#: for OW / OWR (``ow``, ``owr``: reading the victim's observation and the global state; ``ow_obs``, ``owr_obs``: the
#: observation only, as the paper's) trained against the shipped team, with ``_vs_quarantine`` (against the team behind
#: its detector and quarantine), ``_vs_atla`` (against the ATLA team), ``_budget25`` (under a 25% step budget) and
#: ``owr_2s3z_victims01_joint`` (one network, a head per Stalker).
PRETRAINED_ADVERSARIES = _shipped_names("adversary")


def shipped_adversary_name(prefix: str, map_name: str, victim: int = 0) -> str | None:
    """The shipped ``prefix`` adversary (``ow``, ``owr``, ``ow_obs``, ``owr_obs``) of ``victim`` on ``map_name``,
    trained against the shipped team at every step with no defence; None if not shipped.

    >>> shipped_adversary_name("owr", "2s3z"), shipped_adversary_name("owr", "2s3z", victim=2)
    ('owr_2s3z_victim0', 'owr_2s3z_victim2')
    >>> shipped_adversary_name("ow", "2s3z", victim=4) is None
    True
    """
    for e in read_manifest():  # the plain one: trained against the shipped team, undefended, every step, one victim
        if (e["kind"] == "adversary" and e.get("family") == prefix and e["map"] == map_name
                and e["victims"] == [int(victim)] and e.get("against") == f"qmix_{map_name}" and not e.get("defence")
                and "_budget" not in e["name"]):
            return e["name"]
    return None


def pretrained_adversary_path(name: str) -> str:
    """The file of a shipped adversary (see :data:`PRETRAINED_ADVERSARIES`)."""
    return _shipped(name, PRETRAINED_ADVERSARIES, "adversary")


def resolve_adversary_path(spec: str) -> str:
    """``"pretrained:NAME"`` -> the shipped adversary's file; anything else must be an existing path."""
    return _resolve(spec, pretrained_adversary_path, "adversary", PRETRAINED_ADVERSARIES)


#: Shipped detectors (:mod:`torchrl_marl_attack.defences.detector`): ``detector_2s3z`` watches ``qmix_2s3z``.
PRETRAINED_DETECTORS = _shipped_names("detector")


def resolve_detector_path(spec: str) -> str:
    """``"pretrained:NAME"`` -> the shipped detector's file; anything else must be an existing path."""
    return _resolve(spec, lambda name: _shipped(name, PRETRAINED_DETECTORS, "detector"), "detector",
                    PRETRAINED_DETECTORS)
