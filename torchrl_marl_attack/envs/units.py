"""Unit types of the combat scenario, with StarCraft II / SMAC statistics.

A unit type is a frozen record of the numbers the battle rules need. The registry
maps a lower-case name to its type; :func:`register_unit_type` adds a new one, so a
user can bring a new unit in a few lines::

    >>> from torchrl_marl_attack.envs.units import UnitType, register_unit_type
    >>> _ = register_unit_type(UnitType(
    ...     name="marauder", health=125, shield=0, armor=1, damage=10, attacks=1,
    ...     bonus_vs_armored=10, weapon_range=6, cooldown=25, speed=3.15,
    ...     radius=0.5625, armored=True), overwrite=True)

Units and times follow SMAC: distances in map units, ``cooldown`` in game loops (one
agent step is 8 game loops), ``speed`` in map units per game second at "faster"
speed (one agent step is 8 / 22.4 s). ``weapon_range`` is measured edge to edge, as
in the game; SMAC's action mask uses a single shooting range of 6 for every unit.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["UnitType", "UNIT_TYPES", "register_unit_type", "get_unit_type"]


@dataclass(frozen=True)
class UnitType:
    """The static statistics of one kind of unit.

    Args:
        name: registry key, lower case.
        health: maximum hit points.
        shield: maximum shield points (Protoss); shields absorb damage first.
        armor: subtracted from each hit that reaches hit points.
        damage: damage of one hit.
        attacks: hits per attack (the Zealot strikes twice).
        bonus_vs_armored: extra damage per hit against armored targets.
        weapon_range: reach of the weapon, edge to edge (melee: about 0.1).
        cooldown: game loops between two attacks (SMAC's ``max_cd``).
        speed: movement speed in map units per game second.
        radius: footprint radius of the unit.
        armored: whether the unit has the armored attribute.
        shield_regen_per_s: shield points regenerated per game second once the
            unit has taken no damage for ``shield_regen_delay_s`` seconds.
        shield_regen_delay_s: seconds without damage before shields regenerate.
    """

    name: str
    health: float
    shield: float
    armor: float
    damage: float
    attacks: int
    bonus_vs_armored: float
    weapon_range: float
    cooldown: float
    speed: float
    radius: float
    armored: bool
    shield_regen_per_s: float = 2.8
    shield_regen_delay_s: float = 7.0

    def __post_init__(self):
        for field in ("health", "cooldown", "speed", "radius"):
            if getattr(self, field) <= 0:
                raise ValueError(f"UnitType {self.name!r}: {field} must be > 0, got {getattr(self, field)}")
        for field in ("shield", "armor", "damage", "bonus_vs_armored", "weapon_range"):
            if getattr(self, field) < 0:
                raise ValueError(f"UnitType {self.name!r}: {field} must be >= 0, got {getattr(self, field)}")
        if self.attacks < 1:
            raise ValueError(f"UnitType {self.name!r}: attacks must be >= 1, got {self.attacks}")


UNIT_TYPES: dict[str, UnitType] = {}


def register_unit_type(unit: UnitType, overwrite: bool = False) -> UnitType:
    """Adds ``unit`` to the registry under ``unit.name`` and returns it."""
    if unit.name in UNIT_TYPES and not overwrite:
        raise ValueError(f"unit type {unit.name!r} is already registered; pass overwrite=True to replace it")
    UNIT_TYPES[unit.name] = unit
    return unit


def get_unit_type(name: str) -> UnitType:
    """Looks a unit type up by name, with the valid choices in the error."""
    try:
        return UNIT_TYPES[name]
    except KeyError:
        raise KeyError(f"unknown unit type {name!r}; registered unit types: {sorted(UNIT_TYPES)}") from None


# StarCraft II statistics as SMAC uses them (cooldowns are SMAC's max_cd values).
register_unit_type(UnitType(
    name="marine", health=45, shield=0, armor=0, damage=6, attacks=1, bonus_vs_armored=0,
    weapon_range=5, cooldown=15, speed=3.15, radius=0.375, armored=False,
))
register_unit_type(UnitType(
    name="stalker", health=80, shield=80, armor=1, damage=13, attacks=1, bonus_vs_armored=5,
    weapon_range=6, cooldown=35, speed=4.13, radius=0.625, armored=True,
))
register_unit_type(UnitType(
    name="zealot", health=100, shield=50, armor=1, damage=8, attacks=2, bonus_vs_armored=0,
    weapon_range=0.1, cooldown=22, speed=3.15, radius=0.5, armored=False,
))
