"""torchrl-marl-attack: robustness of cooperative multi-agent RL teams to observation attacks.

Start with :func:`make_env`, a batched SMAC-like battle as a TorchRL env::

    >>> import torchrl_marl_attack as tma
    >>> env = tma.make_env("2s3z", num_envs=16, seed=0)
"""

from torchrl_marl_attack.envs import (
    MAPS,
    CombatEnv,
    CombatParallelEnv,
    CombatScenario,
    MapSpec,
    UnitType,
    make_env,
    register_map,
    register_unit_type,
)

__version__ = "0.5.0"

__all__ = ["CombatEnv", "CombatParallelEnv", "CombatScenario", "MAPS", "MapSpec", "UnitType", "make_env", "register_map",
           "register_unit_type", "__version__"]
