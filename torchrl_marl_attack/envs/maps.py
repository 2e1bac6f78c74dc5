"""Battle maps: which units fight, on how large a field, for how many steps.

SMAC's micromanagement maps are symmetric compositions. A :class:`MapSpec` names the
unit types of each side (in agent order: SMAC sorts allies by unit type, so the two
Stalkers of ``2s3z`` are agents 0 and 1), the field size and the episode limit.
Adding a map takes one call::

    >>> from torchrl_marl_attack.envs.maps import MapSpec, register_map
    >>> _ = register_map(MapSpec("1s2z", allies=("stalker",) + ("zealot",) * 2,
    ...                          enemies=("stalker",) + ("zealot",) * 2, episode_limit=100),
    ...                  overwrite=True)
"""

from __future__ import annotations

from dataclasses import dataclass, field

from torchrl_marl_attack.envs.units import get_unit_type

__all__ = ["MapSpec", "MAPS", "register_map", "get_map"]


@dataclass(frozen=True)
class MapSpec:
    """A battle map.

    Args:
        name: registry key (SMAC's map name).
        allies: unit type names of the learning team, in agent order.
        enemies: unit type names of the scripted team, in order.
        episode_limit: agent steps before the battle is cut off (a truncation).
        size: width and height of the rectangular, fully walkable field.
        spawn_gap: distance between the centres of the two starting groups;
            larger than the sight range (9) so that battles start unseen.
        spawn_spacing: distance between neighbouring units in a starting column.
        spawn_jitter: half-width of the uniform noise added to each start position;
            it makes battles differ from each other.
    """

    name: str
    allies: tuple[str, ...]
    enemies: tuple[str, ...]
    episode_limit: int = 120
    size: tuple[float, float] = (32.0, 32.0)
    spawn_gap: float = 14.0
    spawn_spacing: float = 1.5
    spawn_jitter: float = 1.0
    unit_types: tuple[str, ...] = field(init=False)

    def __post_init__(self):
        if not self.allies or not self.enemies:
            raise ValueError(f"map {self.name!r}: both sides need at least one unit")
        if self.episode_limit < 1:
            raise ValueError(f"map {self.name!r}: episode_limit must be >= 1, got {self.episode_limit}")
        for name in self.allies + self.enemies:
            get_unit_type(name)  # raises with the valid names
        # Distinct unit types in order of first appearance: the order of the unit
        # type one-hot in observations and state (SMAC's unit_type_bits).
        seen: list[str] = []
        for name in self.allies + self.enemies:
            if name not in seen:
                seen.append(name)
        object.__setattr__(self, "unit_types", tuple(seen))

    @property
    def n_agents(self) -> int:
        return len(self.allies)

    @property
    def n_enemies(self) -> int:
        return len(self.enemies)

    @property
    def n_actions(self) -> int:
        """SMAC's action count: no-op, stop, 4 moves, then one attack per enemy."""
        return 6 + self.n_enemies


MAPS: dict[str, MapSpec] = {}


def register_map(spec: MapSpec, overwrite: bool = False) -> MapSpec:
    """Adds ``spec`` to the registry under ``spec.name`` and returns it."""
    if spec.name in MAPS and not overwrite:
        raise ValueError(f"map {spec.name!r} is already registered; pass overwrite=True to replace it")
    MAPS[spec.name] = spec
    return spec


def get_map(name: str | MapSpec) -> MapSpec:
    """Returns the registered map ``name`` (a :class:`MapSpec` passes through)."""
    if isinstance(name, MapSpec):
        return name
    try:
        return MAPS[name]
    except KeyError:
        raise KeyError(f"unknown map {name!r}; registered maps: {sorted(MAPS)}") from None


# SMAC compositions and episode limits.
register_map(MapSpec("3m", allies=("marine",) * 3, enemies=("marine",) * 3, episode_limit=60))
register_map(MapSpec("8m", allies=("marine",) * 8, enemies=("marine",) * 8, episode_limit=120))
register_map(MapSpec("2s3z", allies=("stalker",) * 2 + ("zealot",) * 3,
                     enemies=("stalker",) * 2 + ("zealot",) * 3, episode_limit=120))
register_map(MapSpec("3s5z", allies=("stalker",) * 3 + ("zealot",) * 5,
                     enemies=("stalker",) * 3 + ("zealot",) * 5, episode_limit=150))
