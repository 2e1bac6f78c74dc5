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
        ally_shield = battle.ally_shield
        enemy_shield = battle.enemy_shield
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


def observe(
    battle: Battle,
    last_action: bool = True,
    agent_id: bool = True,
    dist: torch.Tensor | None = None,
    mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """Every ally's observation, [B, n_agents, obs_dim], values in [-1, 1].

    ``dist`` and ``mask`` may be passed when the caller has them already. Each
    feature is computed as a contiguous [B, A, K] plane and every block is
    interleaved into the output with one copy: writing 1-wide strided slices
    feature by feature is several times slower.
    """
    A, E, B = battle.n_agents, battle.n_enemies, battle.batch_size
    sight = battle.config.sight_range
    dev = battle.device
    if dist is None:
        dist = battle.distances()
    if mask is None:
        mask = battle.action_mask(dist)
    alive = battle.alive
    alive_a = alive[:, :A]
    hp = battle.health / battle.max_health
    sh = battle.shield / battle.max_shield.clamp(min=1e-6)
    ally_shield, enemy_shield = battle.ally_shield, battle.enemy_shield
    T = len(battle.map.unit_types) if len(battle.map.unit_types) > 1 else 0
    fe, fa, fo = 5 + enemy_shield + T, 5 + ally_shield + T, 1 + ally_shield + T
    base = 4 + E * fe + (A - 1) * fa + fo
    size = base + (battle.n_actions if last_action else 0) + (A if agent_id else 0)
    out = torch.empty(B, A, size, device=dev)
    x, y = battle.pos[..., 0], battle.pos[..., 1]
    xa, ya = x[:, :A, None], y[:, :A, None]
    out[..., 0:4] = mask[..., 2:6] & alive_a[..., None]

    # enemies: planes [K, B, A, E]; zero beyond sight or dead
    planes = torch.empty(fe, B, A, E, device=dev)
    d_e = dist[:, :A, A:]
    planes[0] = mask[..., 6:]
    torch.div(d_e, sight, out=planes[1])
    torch.div(x[:, None, A:] - xa, sight, out=planes[2])
    torch.div(y[:, None, A:] - ya, sight, out=planes[3])
    planes[4] = hp[:, None, A:]
    k = 5
    if enemy_shield:
        planes[5] = sh[:, None, A:]
        k = 6
    if T:
        planes[k : k + T] = torch.nn.functional.one_hot(battle.type_index[A:], T).float().T[:, None, None, :]
    planes.mul_((d_e < sight) & alive[:, None, A:] & alive_a[..., None])
    out[..., 4 : 4 + E * fe].unflatten(-1, (E, fe)).copy_(planes.permute(1, 2, 3, 0))

    # other allies, in agent order without the observer: planes [K, B, A, A-1]
    if A > 1:
        others = battle._other_allies
        flat = others.flatten()
        pick = lambda t: t.index_select(1, flat).view(B, A, A - 1)  # noqa: E731
        planes = torch.empty(fa, B, A, A - 1, device=dev)
        d_o = dist[:, :A, :A].gather(2, others.expand(B, A, A - 1))
        planes[0] = 1.0
        torch.div(d_o, sight, out=planes[1])
        torch.div(pick(x[:, :A]) - xa, sight, out=planes[2])
        torch.div(pick(y[:, :A]) - ya, sight, out=planes[3])
        planes[4] = pick(hp[:, :A])
        k = 5
        if ally_shield:
            planes[5] = pick(sh[:, :A])
            k = 6
        if T:
            types = torch.nn.functional.one_hot(battle.type_index[:A], T).float()
            planes[k : k + T] = types[others].permute(2, 0, 1)[:, None]
        planes.mul_((d_o < sight) & pick(alive_a) & alive_a[..., None])
        out[..., 4 + E * fe : base - fo].unflatten(-1, (A - 1, fa)).copy_(planes.permute(1, 2, 3, 0))

    # own features
    planes = torch.empty(fo, B, A, device=dev)
    planes[0] = hp[:, :A]
    k = 1
    if ally_shield:
        planes[1] = sh[:, :A]
        k = 2
    if T:
        planes[k : k + T] = torch.nn.functional.one_hot(battle.type_index[:A], T).float().T[:, None, :]
    planes.mul_(alive_a)
    out[..., base - fo : base].copy_(planes.permute(1, 2, 0))

    c = base
    if last_action:
        block = out[..., c : c + battle.n_actions]
        block.zero_()
        block.scatter_(-1, battle.last_action[..., None], 1.0)
        c += battle.n_actions
    if agent_id:
        out[..., c : c + A] = torch.eye(A, device=dev)
    return out


def state_size(battle: Battle) -> int:
    """Length of the global state vector (120 for 2s3z)."""
    A, E = battle.n_agents, battle.n_enemies
    n_types = len(battle.map.unit_types) if len(battle.map.unit_types) > 1 else 0
    ally_shield = int(battle.ally_shield)
    enemy_shield = int(battle.enemy_shield)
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
    if battle.ally_shield:
        ally.append(sh[:, :A, None])
    if battle.enemy_shield:
        enemy.append(sh[:, A:, None])
    t_a, t_e = _type_one_hot(battle, slice(0, A)), _type_one_hot(battle, slice(A, None))
    if t_a is not None:
        ally.append(t_a.expand(B, A, -1))
        enemy.append(t_e.expand(B, battle.n_enemies, -1))
    ally = torch.cat(ally, -1) * alive[:, :A]
    enemy = torch.cat(enemy, -1) * alive[:, A:]
    last = torch.nn.functional.one_hot(battle.last_action, battle.n_actions).float()
    return torch.cat([ally.flatten(1), enemy.flatten(1), last.flatten(1)], -1)
