"""What agents and the mixer see: SMAC's observation and global-state layouts.

The per-agent observation follows SMAC's ``get_obs_agent`` order (80 features for
2s3z), optionally followed by the agent's own last action one-hot and its agent id
one-hot, as pymarl appends them (96 for 2s3z, the paper's input):

- move features (4): whether north, south, east, west are available;
- per enemy: attackable, distance, dx, dy (all / sight range), health, [shield],
  [unit type one-hot];
- per other ally: visible, distance, dx, dy, health, [shield], [unit type];
- own: health, [shield], [unit type].

Shield features exist where that side's units have shields, unit-type bits where the
map has more than one unit type, as in SMAC. Units beyond sight range (or dead) give
zeros, and a dead agent's whole observation is zero.

:class:`ObservationLayout` names every feature and says which are continuous (the
rest are flags and one-hots), so attacks can perturb only the continuous ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchrl_marl_attack.envs.battle import Battle

__all__ = ["ObservationLayout", "observe", "global_state", "state_size"]


@dataclass(frozen=True)
class ObservationLayout:
    """Names and kinds of the features of one agent's observation.

    Attributes:
        names: one name per feature, in order (``"enemy2/health"``, ...).
        continuous: per feature, whether it is a continuous quantity (distance,
            offset, health, shield) rather than a flag or a one-hot.
    """

    names: tuple[str, ...]
    continuous: tuple[bool, ...]

    @property
    def size(self) -> int:
        return len(self.names)

    def continuous_mask(self, device: torch.device | str = "cpu") -> torch.Tensor:
        """Bool tensor [size]: True for the continuous features."""
        return torch.tensor(self.continuous, dtype=torch.bool, device=device)

    def index(self, name: str) -> int:
        """Position of the feature called ``name``."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no observation feature {name!r}; features are {list(self.names)}") from None

    @classmethod
    def for_battle(cls, battle: Battle, last_action: bool = True, agent_id: bool = True) -> "ObservationLayout":
        m = battle.map
        types = m.unit_types if len(m.unit_types) > 1 else ()
        ally_shield = battle.max_shield[: battle.n_agents].max() > 0
        enemy_shield = battle.max_shield[battle.n_agents :].max() > 0
        names: list[str] = []
        cont: list[bool] = []

        def add(name, is_cont):
            names.append(name)
            cont.append(is_cont)

        for d in ("north", "south", "east", "west"):
            add(f"move/{d}", False)
        for prefix, n, flag, shield in (
            ("enemy", battle.n_enemies, "attackable", enemy_shield),
            ("ally", battle.n_agents - 1, "visible", ally_shield),
        ):
            for k in range(n):
                add(f"{prefix}{k}/{flag}", False)
                for q in ("distance", "dx", "dy", "health"):
                    add(f"{prefix}{k}/{q}", True)
                if shield:
                    add(f"{prefix}{k}/shield", True)
                for t in types:
                    add(f"{prefix}{k}/is_{t}", False)
        add("own/health", True)
        if ally_shield:
            add("own/shield", True)
        for t in types:
            add(f"own/is_{t}", False)
        if last_action:
            for a in range(battle.n_actions):
                add(f"last_action/{a}", False)
        if agent_id:
            for i in range(battle.n_agents):
                add(f"agent_id/{i}", False)
        return cls(tuple(names), tuple(cont))


def _type_one_hot(battle: Battle, units: slice) -> torch.Tensor | None:
    n_types = len(battle.map.unit_types)
    if n_types < 2:
        return None
    return torch.nn.functional.one_hot(battle.type_index[units], n_types).float()


def observe(battle: Battle, last_action: bool = True, agent_id: bool = True, dist: torch.Tensor | None = None) -> torch.Tensor:
    """Every ally's observation, [B, n_agents, obs_dim], values in [-1, 1]."""
    A, E, B = battle.n_agents, battle.n_enemies, battle.batch_size
    sight = battle.config.sight_range
    if dist is None:
        dist = battle.distances()
    alive = battle.alive
    alive_a = alive[:, :A]
    pos_a = battle.pos[:, :A]
    hp = battle.health / battle.max_health
    sh = battle.shield / battle.max_shield.clamp(min=1e-6)
    ally_shield = bool(battle.max_shield[:A].max() > 0)
    enemy_shield = bool(battle.max_shield[A:].max() > 0)
    mask = battle.action_mask(dist)

    move = mask[..., 2:6].float()

    # enemies, [B, A, E, *]
    d_e = dist[:, :A, A:]
    rel_e = (battle.pos[:, None, A:] - pos_a[:, :, None]) / sight
    vis_e = (d_e < sight) & alive[:, None, A:]
    parts = [mask[..., 6:].float()[..., None], (d_e / sight)[..., None], rel_e, hp[:, None, A:, None].expand(B, A, E, 1)]
    if enemy_shield:
        parts.append(sh[:, None, A:, None].expand(B, A, E, 1))
    types = _type_one_hot(battle, slice(A, None))
    if types is not None:
        parts.append(types.expand(B, A, E, -1))
    enemy_feats = torch.cat(parts, -1) * vis_e[..., None]

    # other allies, [B, A, A-1, *], in agent order without the observer
    others = battle._other_allies  # [A, A-1]
    if A > 1:
        d_o = dist[:, :A, :A].gather(2, others.expand(B, A, A - 1))
        pos_o = pos_a[:, others]  # [B, A, A-1, 2]
        rel_o = (pos_o - pos_a[:, :, None]) / sight
        vis_o = (d_o < sight) & alive_a[:, others]
        parts = [torch.ones_like(d_o)[..., None], (d_o / sight)[..., None], rel_o, hp[:, :A][:, others][..., None]]
        if ally_shield:
            parts.append(sh[:, :A][:, others][..., None])
        types = _type_one_hot(battle, slice(0, A))
        if types is not None:
            parts.append(types[others].expand(B, A, A - 1, -1))
        ally_feats = torch.cat(parts, -1) * vis_o[..., None]
    else:
        ally_feats = pos_a.new_zeros(B, A, 0, 0)

    own = [hp[:, :A, None]]
    if ally_shield:
        own.append(sh[:, :A, None])
    types = _type_one_hot(battle, slice(0, A))
    if types is not None:
        own.append(types.expand(B, A, -1))
    own = torch.cat(own, -1)

    obs = torch.cat([move, enemy_feats.flatten(2), ally_feats.flatten(2), own], -1) * alive_a[..., None]
    extras = [obs]
    if last_action:
        extras.append(torch.nn.functional.one_hot(battle.last_action, battle.n_actions).float())
    if agent_id:
        extras.append(torch.eye(A, device=battle.device).expand(B, A, A))
    return torch.cat(extras, -1) if len(extras) > 1 else obs


def state_size(battle: Battle) -> int:
    """Length of the global state vector (120 for 2s3z)."""
    A, E = battle.n_agents, battle.n_enemies
    n_types = len(battle.map.unit_types) if len(battle.map.unit_types) > 1 else 0
    ally_shield = int(battle.max_shield[:A].max() > 0)
    enemy_shield = int(battle.max_shield[A:].max() > 0)
    return A * (4 + ally_shield + n_types) + E * (3 + enemy_shield + n_types) + A * battle.n_actions


def global_state(battle: Battle) -> torch.Tensor:
    """SMAC's global state for the mixer, [B, state_size], zeros for dead units.

    Allies: health, weapon cooldown, x and y relative to the centre (divided by the
    field size), [shield], [unit type]; enemies: health, x, y, [shield], [unit type];
    then every ally's last action one-hot.
    """
    A, B = battle.n_agents, battle.batch_size
    hp = battle.health / battle.max_health
    sh = battle.shield / battle.max_shield.clamp(min=1e-6)
    rel = (battle.pos - battle.field_size / 2) / battle.field_size
    cd = battle.cooldown / battle.max_cooldown
    alive = battle.alive[..., None].float()
    ally = [hp[:, :A, None], cd[:, :A, None], rel[:, :A]]
    enemy = [hp[:, A:, None], rel[:, A:]]
    if battle.max_shield[:A].max() > 0:
        ally.append(sh[:, :A, None])
    if battle.max_shield[A:].max() > 0:
        enemy.append(sh[:, A:, None])
    t_a, t_e = _type_one_hot(battle, slice(0, A)), _type_one_hot(battle, slice(A, None))
    if t_a is not None:
        ally.append(t_a.expand(B, A, -1))
        enemy.append(t_e.expand(B, battle.n_enemies, -1))
    ally = torch.cat(ally, -1) * alive[:, :A]
    enemy = torch.cat(enemy, -1) * alive[:, A:]
    last = torch.nn.functional.one_hot(battle.last_action, battle.n_actions).float()
    return torch.cat([ally.flatten(1), enemy.flatten(1), last.flatten(1)], -1)
