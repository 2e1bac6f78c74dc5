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

from torchrl_marl_attack.envs.battle import Battle, battle_major

__all__ = ["ObservationLayout", "observe", "global_state", "state_size", "features"]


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

    ``dist`` (:meth:`Battle.distances`) and ``mask`` (:meth:`Battle.action_mask`) may be
    passed when the caller has them already; :func:`features` computes the masks, the
    observations and the state together.
    """
    observer_dist = battle.observer_distances(dist)
    mask = battle.unit_major_action_mask(observer_dist) if mask is None else mask.permute(1, 2, 0).contiguous()
    return battle_major(_unit_major_observations(battle, observer_dist, mask, last_action, agent_id))


def features(battle: Battle, last_action: bool = True, agent_id: bool = True):
    """``(action_mask, observations, state)`` of every battle: :meth:`Battle.action_mask`,
    :func:`observe` and :func:`global_state`, from one set of unit-major intermediates.

    Example:
        >>> from torchrl_marl_attack.envs import Battle
        >>> mask, obs, state = features(Battle("2s3z", batch_size=4))
        >>> mask.shape, obs.shape, state.shape
        (torch.Size([4, 5, 11]), torch.Size([4, 5, 96]), torch.Size([4, 120]))
    """
    observer_dist = battle.observer_distances()
    mask = battle.unit_major_action_mask(observer_dist)
    obs = _unit_major_observations(battle, observer_dist, mask, last_action, agent_id)
    return battle_major(mask), battle_major(obs), global_state(battle)


def _unit_major_observations(battle: Battle, d: torch.Tensor, mask: torch.Tensor, last_action: bool,
                             agent_id: bool) -> torch.Tensor:
    """:func:`observe` unit-major, [n_agents, obs_dim, B], from :meth:`Battle.observer_distances` ``d`` and
    :meth:`Battle.unit_major_action_mask` ``mask``.

    Why unit-major: torch's CPU loops run along the innermost dimension, so with the battles
    outermost every broadcast over agents and units ran loops of 5-10 elements and the
    interleaving copies were strided (the reason of the battle's unit-major step); written with
    the battles innermost, the features cost one transposing copy at the end. Every value comes
    from the same elementwise expression as before, the same bits (``tests/test_env.py``).
    """
    A, E, B = battle.n_agents, battle.n_enemies, battle.batch_size
    sight = battle.config.sight_range
    dev = battle.device
    ally_shield, enemy_shield = battle.ally_shield, battle.enemy_shield
    T = len(battle.map.unit_types) if len(battle.map.unit_types) > 1 else 0
    fe, fa, fo = 5 + enemy_shield + T, 5 + ally_shield + T, 1 + ally_shield + T
    base = 4 + E * fe + (A - 1) * fa + fo
    size = base + (battle.n_actions if last_action else 0) + (A if agent_id else 0)
    xy = battle.pos.permute(2, 1, 0).contiguous()  # [2, U, B]
    alive = battle.alive.t().contiguous()
    alive_a = alive[:A]
    hp = battle.health.t().contiguous() / battle.max_health[:, None]
    sh = battle.shield.t().contiguous() / battle.max_shield.clamp(min=1e-6)[:, None]
    out = torch.empty(A, size, B, device=dev)
    out[:, 0:4] = mask[:, 2:6] & alive_a[:, None]

    # enemies: [A, E, feature, B]; zero beyond sight or dead
    block = out[:, 4 : 4 + E * fe].view(A, E, fe, B)
    d_e = d[:, A:]
    block[:, :, 0] = mask[:, 6:]
    torch.div(d_e, sight, out=block[:, :, 1])
    torch.div(xy[:, None, A:] - xy[:, :A, None], sight, out=block[:, :, 2:4].permute(2, 0, 1, 3))  # dx, dy
    block[:, :, 4] = hp[None, A:]
    k = 5
    if enemy_shield:
        block[:, :, 5] = sh[None, A:]
        k = 6
    if T:
        block[:, :, k : k + T] = torch.nn.functional.one_hot(battle.type_index[A:], T).float()[None, :, :, None]
    visible = (d_e < sight) & alive[None, A:] & alive_a[:, None]
    block.mul_(visible[:, :, None].to(block.dtype))  # x * 1.0 or x * 0.0, as x * True / False gives

    # other allies, in agent order without the observer: [A, A-1, feature, B]
    if A > 1:
        others = battle._other_allies  # [A, A-1]
        block = out[:, 4 + E * fe : base - fo].view(A, A - 1, fa, B)
        d_o = d[:, :A].gather(1, others[..., None].expand(A, A - 1, B))
        block[:, :, 0] = 1.0
        torch.div(d_o, sight, out=block[:, :, 1])
        torch.div(xy[:, others] - xy[:, :A, None], sight, out=block[:, :, 2:4].permute(2, 0, 1, 3))
        block[:, :, 4] = hp[others]
        k = 5
        if ally_shield:
            block[:, :, 5] = sh[others]
            k = 6
        if T:
            types = torch.nn.functional.one_hot(battle.type_index[:A], T).float()
            block[:, :, k : k + T] = types[others][..., None]
        visible = (d_o < sight) & alive[others] & alive_a[:, None]
        block.mul_(visible[:, :, None].to(block.dtype))

    # own features
    block = out[:, base - fo : base]
    block[:, 0] = hp[:A]
    k = 1
    if ally_shield:
        block[:, 1] = sh[:A]
        k = 2
    if T:
        block[:, k : k + T] = torch.nn.functional.one_hot(battle.type_index[:A], T).float()[:, :, None]
    block.mul_(alive_a[:, None].to(block.dtype))

    c = base
    if last_action:
        block = out[:, c : c + battle.n_actions]
        block.zero_()
        block.scatter_(1, battle.last_action.t()[:, None], 1.0)
        c += battle.n_actions
    if agent_id:
        out[:, c : c + A] = torch.eye(A, device=dev)[..., None]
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
    then every ally's last action one-hot. Written unit-major and transposed once (see
    :func:`features`).
    """
    A, E, B = battle.n_agents, battle.n_enemies, battle.batch_size
    T = len(battle.map.unit_types) if len(battle.map.unit_types) > 1 else 0
    ally_shield, enemy_shield = int(battle.ally_shield), int(battle.enemy_shield)
    fa, fe = 4 + ally_shield + T, 3 + enemy_shield + T
    out = torch.empty(state_size(battle), B, device=battle.device)
    hp = battle.health.t().contiguous() / battle.max_health[:, None]
    sh = battle.shield.t().contiguous() / battle.max_shield.clamp(min=1e-6)[:, None]
    centre, size = battle.field_size / 2, battle.field_size
    x, y = battle.pos.permute(2, 1, 0)
    rx, ry = (x - centre[0]) / size[0], (y - centre[1]) / size[1]
    alive = battle.alive.t().to(out.dtype)
    types = torch.nn.functional.one_hot(battle.type_index, T).float()[..., None] if T else None

    ally = out[: A * fa].view(A, fa, B)
    ally[:, 0] = hp[:A]
    ally[:, 1] = battle.cooldown[:, :A].t().contiguous() / battle.max_cooldown[:A, None]
    ally[:, 2], ally[:, 3] = rx[:A], ry[:A]
    if ally_shield:
        ally[:, 4] = sh[:A]
    if T:
        ally[:, 4 + ally_shield :] = types[:A]
    ally.mul_(alive[:A, None])

    enemy = out[A * fa : A * fa + E * fe].view(E, fe, B)
    enemy[:, 0] = hp[A:]
    enemy[:, 1], enemy[:, 2] = rx[A:], ry[A:]
    if enemy_shield:
        enemy[:, 3] = sh[A:]
    if T:
        enemy[:, 3 + enemy_shield :] = types[A:]
    enemy.mul_(alive[A:, None])

    last = out[A * fa + E * fe :].view(A, battle.n_actions, B)
    last.zero_()
    last.scatter_(1, battle.last_action.t()[:, None], 1.0)
    return battle_major(out[None]).view(B, -1)
