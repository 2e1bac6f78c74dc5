"""Registries of the extension points: a name, the class (or factory) it stands for, its options with their
defaults, declared once where the class is defined.

:class:`Registry` is one table per extension point (the crafters: :data:`torchrl_marl_attack.attacks.CRAFTER_REGISTRY`);
the factory, the spec checks and the docs read names, options and defaults from it, so that adding one is one file
and its registration::

    from torchrl_marl_attack.attacks import Crafter, register_crafter

    @register_crafter
    class NoisyCrafter(Crafter):
        name = "noisy"
        options = {"sigma": 0.1}              # its options and their defaults, the one source
        ...

Why our own: Hydra's ``_target_`` instantiates any class but knows nothing of a class's options or of the
names a spec may use; ART's ``attack_params`` lists an attack's parameters on the class, which is the idea
kept here, with the registry the name -> class table that a data door (``AttackSpec.from_dict``) needs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

__all__ = ["Registry", "RegistryNames", "RegistryOptions", "registries", "registries_markdown"]


class Registry:
    """Name -> entry, with each entry's options and defaults; names are case-insensitive, stored lower-case.

        >>> r = Registry("widget")
        >>> _ = r.register("Big", dict, options={"size": 3})
        >>> r.names(), r.options("big"), r.get("big") is dict
        (('big',), {'size': 3}, True)
        >>> r.get("small")
        Traceback (most recent call last):
        ...
        ValueError: unknown widget 'small'; choose one of ['big']
    """

    def __init__(self, kind: str):
        self.kind = kind
        self._entries: dict[str, tuple[object, dict]] = {}

    def register(self, name: str, entry, options: Mapping | None = None, overwrite: bool = False):
        """Adds ``entry`` as ``name`` with ``options`` (name -> default); an existing name needs ``overwrite``."""
        if not isinstance(name, str) or not name.strip():
            raise ValueError(f"a {self.kind} name must be a non-empty string, got {name!r}")
        key = name.strip().lower()
        if key in self._entries and not overwrite and self._entries[key][0] is not entry:
            raise ValueError(f"{self.kind} {key!r} is already registered ({self._entries[key][0]!r}); pass "
                             f"overwrite=True to replace it")
        self._entries[key] = (entry, dict(options or {}))
        return entry

    def unregister(self, name: str) -> None:
        self._entries.pop(str(name).strip().lower(), None)

    def names(self) -> tuple[str, ...]:
        return tuple(self._entries)

    def __contains__(self, name) -> bool:
        return isinstance(name, str) and name.strip().lower() in self._entries

    def _key(self, name) -> str:
        key = str(name).strip().lower()
        if key not in self._entries:
            raise ValueError(f"unknown {self.kind} {name!r}; choose one of {list(self._entries)}")
        return key

    def get(self, name):
        return self._entries[self._key(name)][0]

    def options(self, name) -> dict:
        """A copy of ``name``'s options and defaults."""
        return dict(self._entries[self._key(name)][1])

    def register_class(self, cls, base: type, what: str, overwrite: bool = False):
        """Registers ``cls``, a subclass of ``base`` declaring ``name`` (a str) and ``options`` (a dict of defaults)
        as class attributes, under its name; ``what``: the registering function, for the errors."""
        if not (isinstance(cls, type) and issubclass(cls, base)):
            raise TypeError(f"{what} takes a {base.__name__} subclass, got {cls!r}")
        if not isinstance(getattr(cls, "name", None), str) or not isinstance(getattr(cls, "options", None), dict):
            raise TypeError(f"{cls.__name__} must declare name (a str) and options (a dict of defaults) as class "
                            f"attributes")
        return self.register(cls.name, cls, cls.options, overwrite=overwrite)


class RegistryNames(Sequence):
    """The names of a :class:`Registry`, live (a name registered later is in it), equal to the tuple of them."""

    def __init__(self, registry: Registry):
        self._registry = registry

    def __getitem__(self, i):
        return self._registry.names()[i]

    def __len__(self) -> int:
        return len(self._registry.names())

    def __eq__(self, other) -> bool:
        return isinstance(other, Sequence) and tuple(self) == tuple(other)

    def __hash__(self):
        return hash(tuple(self))

    def __repr__(self) -> str:
        return repr(tuple(self))


class RegistryOptions(Mapping):
    """Name -> options (with defaults) of a :class:`Registry`, live; ``extra`` options shared by every entry
    first (the crafters' budgets)."""

    def __init__(self, registry: Registry, extra: Mapping | None = None):
        self._registry, self._extra = registry, dict(extra or {})

    def __getitem__(self, name) -> dict:
        if name not in self._registry:
            raise KeyError(name)
        return {**self._extra, **self._registry.options(name)}

    def __iter__(self):
        return iter(self._registry.names())

    def __len__(self) -> int:
        return len(self._registry.names())


def registries() -> dict[str, tuple[Registry, str]]:
    """Every extension point's registry, by title, with the function that registers into it."""
    from torchrl_marl_attack.attacks.access import ACCESS_REGISTRY
    from torchrl_marl_attack.attacks.crafters import CRAFTER_REGISTRY
    from torchrl_marl_attack.attacks.factory import TARGET_REGISTRY
    from torchrl_marl_attack.attacks.timing import TIMING_REGISTRY
    from torchrl_marl_attack.defences.defence import MITIGATION_REGISTRY
    from torchrl_marl_attack.envs.tasks import TASK_FAMILY_REGISTRY
    from torchrl_marl_attack.objectives import ADVERSARY_LOSSES, TEAM_LOSSES
    from torchrl_marl_attack.teams.resolve import TEAM_FORMAT_REGISTRY

    return {"Crafters (step 2)": (CRAFTER_REGISTRY, "attacks.register_crafter"),
            "Target policies (step 1)": (TARGET_REGISTRY, "attacks.register_target"),
            "Access modes": (ACCESS_REGISTRY, "attacks.access.register_access"),
            "Timings": (TIMING_REGISTRY, "attacks.timing.register_timing"),
            "Mitigations (what a detector's flag does)": (MITIGATION_REGISTRY, "defences.register_mitigation"),
            "Task families": (TASK_FAMILY_REGISTRY, "envs.tasks.register_task_family"),
            "Team file formats": (TEAM_FORMAT_REGISTRY, "teams.register_team_format"),
            "Adversary losses": (ADVERSARY_LOSSES, "objectives.register_adversary_loss"),
            "Team losses": (TEAM_LOSSES, "objectives.register_team_loss")}


def registries_markdown() -> str:
    """The docs page of every registry's entries and their options with defaults, read from the registries
    (``docs/reference/registries.md``; a test keeps the two equal)."""
    lines = ["# Registries", "",
             "Generated from the registries themselves by `python -c \"import sys; from torchrl_marl_attack.registry "
             "import registries_markdown as m; sys.stdout.write(m())\" > docs/reference/registries.md`: each extension point's names and each entry's "
             "options with their defaults (`null`: no default value). Every crafter also takes the budgets `max_l0`, "
             "`max_l1`, `max_linf` and `continuous_only`; every scheduled timing its budget `fraction`. Add one with the function named under each title "
             "(see [Extending](../guide/extending.md) and the tutorials).", ""]
    for title, (registry, how) in registries().items():
        lines += [f"## {title}", "", f"`torchrl_marl_attack.{how}`", "", "| name | options (defaults) |", "|---|---|"]
        for name in registry.names():
            options = registry.options(name)
            shown = ", ".join(f"`{k}`: `{'null' if v is None else v}`" for k, v in options.items()) or "-"
            lines.append(f"| `{name}` | {shown} |")
        lines.append("")
    return "\n".join(lines).rstrip("\n") + "\n"
