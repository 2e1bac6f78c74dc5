"""Environments: the SMAC-like combat scenario and its TorchRL / PettingZoo views."""

from torchrl_marl_attack.envs.battle import Battle, BattleConfig
from torchrl_marl_attack.envs.maps import MAPS, MapSpec, get_map, register_map
from torchrl_marl_attack.envs.observations import ObservationLayout
from torchrl_marl_attack.envs.pettingzoo_env import CombatParallelEnv, parallel_env
from torchrl_marl_attack.envs.render import BattleRecorder, draw_battle, render_frame, save_png
from torchrl_marl_attack.envs.scenario import CombatScenario
from torchrl_marl_attack.envs.torchrl_env import CombatEnv, make_env
from torchrl_marl_attack.envs.units import UNIT_TYPES, UnitType, get_unit_type, register_unit_type

__all__ = [
    "Battle", "BattleConfig", "BattleRecorder", "CombatEnv", "CombatParallelEnv", "draw_battle", "parallel_env",
    "render_frame", "save_png", "CombatScenario", "MAPS", "MapSpec", "ObservationLayout",
    "UNIT_TYPES", "UnitType", "get_map", "get_unit_type", "make_env", "register_map", "register_unit_type",
]
