"""A grid of robustness cells, declared as data and keyed by structured keys.

A grid is a plain dict (a YAML file, e.g. ``recipes/config/grid/paper.yaml``): sections
of cells, each section a base attack spec and *axes* whose product gives its cells;
every cell runs for each victim and seed. A cell is named by a :class:`CellKey`
(section, the label it takes on each axis, victim, seed), never by a string rebuilt
from its settings, and the report finds cells by those fields.

    >>> from torchrl_marl_attack.experiments import Grid
    >>> grid = Grid.from_dict({
    ...     "adversaries": {"owr": {"policy": "owr", "shipped": "owr"}},
    ...     "sections": {
    ...         "direct": {"episodes": 100, "axes": {"target": {"values": ["lw", "owr"]}},
    ...                    "spec": {"threat": "direct"}},
    ...         "jsma": {"episodes": 50, "spec": {"threat": "perturb", "crafter": "jsma", "target": "lw"},
    ...                  "axes": {"theta": {"values": [0.1, 0.9], "set": "crafter_options.theta"}}}}},
    ...     n_agents=5)
    >>> [str(c.key) for c in grid.cells]
    ['direct/target=lw/v0-s0', 'direct/target=owr/v0-s0', 'jsma/theta=0.1/v0-s0', 'jsma/theta=0.9/v0-s0']
    >>> cell = grid.select("jsma", theta="0.9")[0]
    >>> cell.spec.crafter_options, cell.episodes
    ({'theta': 0.9}, 50)
    >>> Grid.from_dict({"sections": {}, "cels": {}})
    Traceback (most recent call last):
    ...
    ValueError: unknown grid key(s) ['cels']; valid keys: ['victims', 'seeds', 'adversaries', 'sections', 'report']

Section keys: ``episodes`` (battles per cell), ``spec`` (the fields of
:class:`~torchrl_marl_attack.attacks.AttackSpec` every cell shares, but not ``victim``
and ``seed``, which the grid sets), ``axes`` (name -> either ``{values: [...], set:
field}``, each value a cell that sets ``field``, default the axis name, dotted for a
crafter option, or ``{label: {spec fields}}``, each label a cell with those fields),
and optionally ``victims`` (a list, or ``all``) for that section alone. A ``target``
that names an entry of ``adversaries`` (``{policy: ow|owr, checkpoint: path|null,
shipped: prefix, train: [overrides]}``) is that learned target policy with that adversary: the given
checkpoint for the victim it was trained for, else the shipped
``pretrained:<shipped>_<map>`` for victim 0 and ``..._v<victim>`` for another one; a cell of
several victims (``victims: [0, 1]``) uses the given joint checkpoint trained for exactly that
subset (``recipes/train_adversary.py victims=[0,1]``), else each victim's shipped adversary of that policy.
"""

from __future__ import annotations

import copy
import itertools
from dataclasses import dataclass, field
from typing import Any, Mapping

from torchrl_marl_attack.attacks.spec import LEARNED_TARGETS, AttackSpec, check_victim
from torchrl_marl_attack.seeding import check_seed

__all__ = ["CellKey", "Cell", "AdversaryRef", "Grid", "GRID_KEYS", "SECTION_KEYS", "select_sections"]

GRID_KEYS = ("victims", "seeds", "adversaries", "sections", "report")
SECTION_KEYS = ("episodes", "spec", "axes", "victims")
ADVERSARY_KEYS = ("policy", "checkpoint", "shipped", "train")


def _check_keys(d, valid, what: str) -> None:
    if not isinstance(d, Mapping):
        raise ValueError(f"{what} must be a mapping with keys {list(valid)}, got {d!r}")
    unknown = [k for k in d if k not in valid]
    if unknown:
        raise ValueError(f"unknown {what} key(s) {unknown}; valid keys: {list(valid)}")


def _label(value) -> str:
    return str(value)


@dataclass(frozen=True, order=True)
class CellKey:
    """Which cell: its section, the label it takes on each of the section's axes, its victim and seed."""

    section: str
    labels: tuple = ()  # ((axis, label), ...) in the section's axis order
    victim: int = 0
    seed: int = 0

    def label(self, axis: str) -> str | None:
        """The cell's label on ``axis`` (None if the section has no such axis)."""
        return dict(self.labels).get(axis)

    def matches(self, section: str | None = None, victim: int | None = None, seed: int | None = None,
                **labels) -> bool:
        """Whether the key has these fields (None: any); ``labels`` compare as strings."""
        if section is not None and section != self.section:
            return False
        if victim is not None and int(victim) != self.victim:
            return False
        if seed is not None and int(seed) != self.seed:
            return False
        own = dict(self.labels)
        return all(axis in own and own[axis] == _label(v) for axis, v in labels.items())

    @property
    def path(self) -> str:
        """The cell's folder under ``cells/``: ``section/axis=label/.../v<victim>-s<seed>``."""
        return "/".join([self.section, *(f"{a}={v}" for a, v in self.labels), f"v{self.victim}-s{self.seed}"])

    def __str__(self) -> str:
        return self.path

    def to_dict(self) -> dict:
        return {"section": self.section, "labels": dict(self.labels), "victim": self.victim, "seed": self.seed}

    @classmethod
    def from_dict(cls, d: Mapping) -> "CellKey":
        return cls(d["section"], tuple(d.get("labels", {}).items()), int(d.get("victim", 0)), int(d.get("seed", 0)))


@dataclass(frozen=True)
class AdversaryRef:
    """A learned target label of the grid (``ow_obs``, ...): its target policy and where its checkpoint comes from."""

    label: str
    policy: str  # ow | owr
    checkpoint: str | None = None  # a path or pretrained:NAME, for the victim it was trained for
    shipped: str | None = None  # the shipped name's prefix: <shipped>_<map>[_v<victim>]
    train: tuple = ()  # overrides of recipes/config/train_adversary.yaml that train it (how the shipped one was made)


@dataclass(frozen=True)
class Cell:
    """One evaluation of the grid: its key, its attack (``spec.adversary`` resolved when run) and battles."""

    key: CellKey
    spec: AttackSpec
    episodes: int
    adversary: str | None = None  # the label in ``Grid.adversaries`` of a learned target


def _set_path(d: dict, path: str, value) -> None:
    *parents, last = path.split(".")
    for p in parents:
        d = d.setdefault(p, {})
        if not isinstance(d, dict):
            raise ValueError(f"cannot set {path!r}: {p!r} is not a mapping")
    d[last] = value


def _merge(base: dict, extra: Mapping) -> dict:
    out = copy.deepcopy(base)
    for k, v in extra.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _axis_entries(section: str, axis: str, value) -> list[tuple[str, dict]]:
    """The (label, spec fields) of each value of an axis."""
    where = f"section {section!r}, axis {axis!r}"
    if not isinstance(value, Mapping) or not value:
        raise ValueError(f"{where}: an axis is {{values: [...], set: field}} or {{label: {{spec fields}}}}, got {value!r}")
    if "values" in value:
        _check_keys(value, ("values", "set"), f"{where}: axis")
        values = value["values"]
        if not isinstance(values, (list, tuple)) or not values:
            raise ValueError(f"{where}: values must be a non-empty list, got {values!r}")
        target = str(value.get("set") or axis)
        entries = []
        for v in values:
            fields: dict = {}
            _set_path(fields, target, v)
            entries.append((_label(v), fields))
    else:
        entries = []
        for label, fields in value.items():
            if not isinstance(fields, Mapping):
                raise ValueError(f"{where}: label {label!r} needs a mapping of spec fields, got {fields!r}")
            entries.append((_label(label), dict(fields)))
    labels = [label for label, _ in entries]
    if len(set(labels)) != len(labels):
        raise ValueError(f"{where}: repeated labels {labels}")
    return entries


def _victims(value, n_agents: int | None, where: str) -> list[int]:
    if value is None:
        return [0]
    if isinstance(value, str):
        if value.strip().lower() != "all":
            raise ValueError(f"{where}: victims must be a list of agent indices or 'all', got {value!r}")
        if n_agents is None:
            raise ValueError(f"{where}: victims 'all' needs the team size (Grid.from_dict(..., n_agents=N))")
        return list(range(n_agents))
    if isinstance(value, int) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, (list, tuple)) or not value:
        raise ValueError(f"{where}: victims must be a non-empty list of agent indices or 'all', got {value!r}")
    return [check_victim(v, n_agents) for v in value]


def select_sections(grid_dict: Mapping, sections) -> dict:
    """``grid_dict`` with only ``sections`` (a list of section names; None or empty: all), for a part of a grid.

    An unknown name is refused, naming the grid's sections; the report then keeps what the part covers
    (``check_report(..., partial=True)``).
    """
    if not sections:
        return dict(grid_dict)
    have = list((grid_dict.get("sections") or {}))
    unknown = [s for s in sections if s not in have]
    if unknown:
        raise ValueError(f"sections {unknown} are not in the grid; its sections: {have}")
    return {**grid_dict, "sections": {s: grid_dict["sections"][s] for s in sections}}


@dataclass
class Grid:
    """The cells of a robustness evaluation, in the order they run, and the report declared beside them."""

    cells: list[Cell]
    adversaries: dict[str, AdversaryRef] = field(default_factory=dict)
    report: dict = field(default_factory=dict)
    sections: dict[str, list[str]] = field(default_factory=dict)  # section -> its axes, in order

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], n_agents: int | None = None) -> "Grid":
        """The grid of a plain dict (see the module docstring); every key and spec checked, unknown ones refused.

        ``n_agents`` (the team size) checks the victims and expands ``victims: all``.
        """
        _check_keys(d, GRID_KEYS, "grid")
        adversaries = {}
        given = d.get("adversaries") or {}
        if not isinstance(given, Mapping):
            raise ValueError(f"grid: adversaries must be a mapping of label -> {{policy, checkpoint, shipped, train}}, "
                             f"got {given!r}")
        for label, ref in given.items():
            _check_keys(ref, ADVERSARY_KEYS, f"adversary {label!r}")
            policy = str(ref.get("policy", "")).strip().lower()
            if policy not in LEARNED_TARGETS:
                raise ValueError(f"adversary {label!r}: policy {ref.get('policy')!r} is not a learned target "
                                 f"policy; choose one of {list(LEARNED_TARGETS)}")
            if not ref.get("checkpoint") and not ref.get("shipped"):
                raise ValueError(f"adversary {label!r} needs a checkpoint or a shipped name prefix")
            train = ref.get("train") or ()
            if not isinstance(train, (list, tuple)) or not all(isinstance(t, str) for t in train):
                raise ValueError(f"adversary {label!r}: train must be a list of recipe overrides (strings), got {train!r}")
            for key in ("checkpoint", "shipped"):
                if ref.get(key) and not isinstance(ref.get(key), (str, list, tuple)):
                    raise ValueError(f"adversary {label!r}: {key} must be a name or path, got {ref.get(key)!r}")
            adversaries[str(label)] = AdversaryRef(str(label), policy, ref.get("checkpoint") or None,
                                                   ref.get("shipped") or None, tuple(train))
        default_victims = _victims(d.get("victims"), n_agents, "grid")
        seeds = d.get("seeds", [0])
        if isinstance(seeds, int) and not isinstance(seeds, bool):
            seeds = [seeds]
        if not isinstance(seeds, (list, tuple)) or not seeds:
            raise ValueError(f"grid: seeds must be a non-empty list of integers, got {seeds!r}")
        seeds = [check_seed(s) for s in seeds]
        sections = d.get("sections")
        if not isinstance(sections, Mapping):
            raise ValueError(f"grid: sections must be a mapping of section name -> section, got {sections!r}")
        cells, axes_of = [], {}
        for name, section in sections.items():
            name = str(name)
            _check_keys(section, SECTION_KEYS, f"section {name!r}")
            episodes = section.get("episodes")
            if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
                raise ValueError(f"section {name!r}: episodes must be an integer >= 1, got {episodes!r}")
            base = section.get("spec") or {}
            if not isinstance(base, Mapping):
                raise ValueError(f"section {name!r}: spec must be a mapping of attack spec fields, got {base!r}")
            base = dict(base)
            for forbidden in ("victim", "seed"):
                if forbidden in base:
                    raise ValueError(f"section {name!r}: spec sets {forbidden!r}, which the grid sets "
                                     f"(grid or section 'victims', grid 'seeds')")
            axes = section.get("axes") or {}
            if not isinstance(axes, Mapping):
                raise ValueError(f"section {name!r}: axes must be a mapping of axis name -> axis, got {axes!r}")
            if not isinstance(axes, Mapping):
                raise ValueError(f"section {name!r}: axes must be a mapping, got {axes!r}")
            entries = [[(str(axis), label, fields) for label, fields in _axis_entries(name, str(axis), value)]
                       for axis, value in axes.items()]
            axes_of[name] = [str(a) for a in axes]
            victims = _victims(section["victims"], n_agents, f"section {name!r}") if "victims" in section \
                else default_victims
            for combo in itertools.product(*entries) if entries else [()]:
                fields = base
                for _, _, extra in combo:
                    fields = _merge(fields, extra)
                labels = tuple((axis, label) for axis, label, _ in combo)
                fields = dict(fields)
                adversary = None
                target = fields.get("target")
                if isinstance(target, str) and target in adversaries:
                    adversary = target  # several victims: a joint checkpoint of the subset, else each one's shipped
                    fields["target"] = adversaries[target].policy
                for victim in victims:
                    for seed in seeds:
                        key = CellKey(name, labels, victim, seed)
                        try:
                            spec = AttackSpec.from_dict({**fields, "victim": victim, "seed": seed})
                        except ValueError as e:
                            raise ValueError(f"cell {key}: {e}") from None
                        if (spec.target in LEARNED_TARGETS and adversary is None and spec.adversary is None
                                and spec.victims is None):
                            raise ValueError(f"cell {key}: target {spec.target!r} needs an adversary; name an entry "
                                             f"of the grid's adversaries {sorted(adversaries)} as its target")
                        cells.append(Cell(key, spec, episodes, adversary))
        report = d.get("report") or {}
        if not isinstance(report, Mapping):
            raise ValueError(f"grid: report must be a mapping (title, tables, claims, figures), got {report!r}")
        return cls(cells, adversaries, dict(report), axes_of)

    def select(self, section: str | None = None, victim: int | None = None, seed: int | None = None,
               **labels) -> list[Cell]:
        """The cells whose keys match (see :meth:`CellKey.matches`), in grid order."""
        return [c for c in self.cells if c.key.matches(section, victim, seed, **labels)]

    def labels(self, section: str, axis: str) -> list[str]:
        """The labels of ``axis`` in ``section``, in grid order."""
        if section not in self.sections:
            raise KeyError(f"no section {section!r} in the grid; sections: {list(self.sections)}")
        if axis not in self.sections[section]:
            raise KeyError(f"section {section!r} has no axis {axis!r}; its axes: {self.sections[section]}")
        seen = []
        for c in self.cells:
            if c.key.section == section and c.key.label(axis) not in seen:
                seen.append(c.key.label(axis))
        return seen

    @property
    def victims(self) -> list[int]:
        return sorted({c.key.victim for c in self.cells})

    @property
    def seeds(self) -> list[int]:
        return sorted({c.key.seed for c in self.cells})
