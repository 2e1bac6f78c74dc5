"""Hand-written team policies: uniformly random legal actions and focus fire.

They are TensorDict modules with TorchRL's multi-agent keys: they read
``("agents", "observation")`` and ``("agents", "action_mask")`` and write
``("agents", "action")``, so they plug into ``env.rollout``, collectors and
:func:`torchrl_marl_attack.evaluation.evaluate` like a learned policy.
They are the calibration baselines of the combat scenario.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_marl_attack.envs.battle import MOVE_EAST, MOVE_NORTH, MOVE_SOUTH, MOVE_WEST, N_ACTIONS_NO_ATTACK, STOP
from torchrl_marl_attack.envs.observations import ObservationLayout

__all__ = ["RandomLegalPolicy", "FocusFirePolicy", "sample_legal"]

from torchrl_marl_attack.keys import ACTION_KEY, MASK_KEY, OBS_KEY


def sample_legal(mask: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """One uniformly random legal action per row of ``mask`` ([..., n_actions] bool)."""
    if not mask.any(-1).all():
        raise ValueError("every action-mask row needs at least one legal action (no-op for the dead)")
    # the argmax of i.i.d. uniform noise over the legal entries is a uniform legal
    # choice, about 3x faster than torch.multinomial on large batches
    noise = torch.rand(mask.shape, generator=generator, device=mask.device)
    return torch.where(mask, noise, -1.0).argmax(-1)


class RandomLegalPolicy(TensorDictModuleBase):
    """Uniformly random legal actions for every agent.

    Args:
        seed: seed of its own generator (on the CPU); None draws from torch's global RNG.

    Example:
        >>> from torchrl_marl_attack import make_env
        >>> env = make_env("3m", num_envs=4, seed=0)
        >>> td = env.rollout(10, RandomLegalPolicy(seed=0))
    """

    in_keys = [MASK_KEY]
    out_keys = [ACTION_KEY]

    def __init__(self, seed: int | None = None):
        super().__init__()
        self.generator = None
        if seed is not None:
            self.generator = torch.Generator().manual_seed(seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        mask = tensordict.get(MASK_KEY)
        action = sample_legal(mask.cpu(), self.generator).to(mask.device)
        tensordict.set(ACTION_KEY, action)
        return tensordict


class FocusFirePolicy(TensorDictModuleBase):
    """Focus fire: every agent attacks the weakest enemy it can attack.

    From each agent's own observation: ranged units attack the attackable enemy
    with the least health plus shield, so that the team's fire converges; melee
    units attack the weakest enemy within their reach, else walk to the nearest
    attackable one; with no enemy attackable, step toward the nearest visible
    enemy, or advance toward the enemy's side when none is in sight.

    Args:
        layout: the observation layout of the env (``env.layout``).
        reach: per agent, the centre distance at which it can hit (weapon range
            plus both radii), in map units; :meth:`for_env` fills it in. Without
            it every attackable enemy counts as in reach.
        sight_range: the distance the observation's distances are divided by.
        advance: the move action taken with no enemy in sight (the scripted
            enemy starts east of the allies).

    Example:
        >>> from torchrl_marl_attack import make_env
        >>> env = make_env("2s3z", num_envs=4, seed=0)
        >>> td = env.rollout(10, FocusFirePolicy.for_env(env))
    """

    in_keys = [OBS_KEY, MASK_KEY]
    out_keys = [ACTION_KEY]

    def __init__(
        self,
        layout: ObservationLayout,
        reach: torch.Tensor | None = None,
        sight_range: float = 9.0,
        advance: int = MOVE_EAST,
    ):
        super().__init__()
        self.register_buffer("_reach", None if reach is None else torch.as_tensor(reach, dtype=torch.float32) / sight_range)
        n_enemies = sum(1 for n in layout.names if n.endswith("/attackable"))
        if n_enemies == 0:
            raise ValueError("the observation layout has no enemy features; FocusFirePolicy needs SMAC's layout")
        idx = lambda q: torch.tensor([layout.index(f"enemy{k}/{q}") for k in range(n_enemies)])  # noqa: E731
        self.register_buffer("_health", idx("health"))
        self.register_buffer("_dist", idx("distance"))
        self.register_buffer("_dx", idx("dx"))
        self.register_buffer("_dy", idx("dy"))
        if advance not in (MOVE_NORTH, MOVE_SOUTH, MOVE_EAST, MOVE_WEST):
            raise ValueError(f"advance must be a move action (2-5), got {advance}")
        self.advance = advance
        has_shield = "enemy0/shield" in layout.names
        self.register_buffer("_shield", idx("shield") if has_shield else torch.zeros(0, dtype=torch.long))

    @classmethod
    def for_env(cls, env) -> "FocusFirePolicy":
        """The policy for a :class:`~torchrl_marl_attack.envs.CombatEnv`, with each agent's reach."""
        battle = env.battle
        A = battle.n_agents
        # reach against a typical enemy: weapon range + own radius + mean enemy radius
        reach = battle.weapon_range[:A] + battle.radius[:A] + battle.radius[A:].mean()
        return cls(env.layout, reach=reach, sight_range=battle.config.sight_range)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs, mask = tensordict.get(OBS_KEY), tensordict.get(MASK_KEY)
        can_attack = mask[..., N_ACTIONS_NO_ATTACK:]
        strength = obs[..., self._health]
        if self._shield.numel():
            strength = strength + obs[..., self._shield]
        dist = obs[..., self._dist]
        in_reach = can_attack
        if self._reach is not None:
            melee = (self._reach < 2.0 / 9.0)[:, None]
            in_reach = can_attack & (~melee | (dist <= self._reach[:, None]))
        weakest = torch.where(in_reach, strength, torch.inf).argmin(-1)
        closest = torch.where(can_attack, dist, torch.inf).argmin(-1)
        target = torch.where(in_reach.any(-1), weakest, closest)
        attack = can_attack.any(-1)

        # nothing to attack: step toward the nearest visible enemy, else advance
        visible = obs[..., self._health] > 0
        nearest = torch.where(visible, dist, torch.inf).argmin(-1, keepdim=True)
        dx = obs[..., self._dx].gather(-1, nearest).squeeze(-1)
        dy = obs[..., self._dy].gather(-1, nearest).squeeze(-1)
        toward = torch.where(
            dx.abs() >= dy.abs(),
            torch.where(dx > 0, MOVE_EAST, MOVE_WEST),
            torch.where(dy > 0, MOVE_NORTH, MOVE_SOUTH),
        )
        move = torch.where(visible.any(-1), toward, self.advance)
        move_legal = mask.gather(-1, move[..., None]).squeeze(-1)
        action = torch.where(attack, target + N_ACTIONS_NO_ATTACK, torch.where(move_legal, move, STOP))
        # the dead have exactly one legal action, no-op
        action = torch.where(mask[..., STOP], action, 0)
        tensordict.set(ACTION_KEY, action)
        return tensordict
