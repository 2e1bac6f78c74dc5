"""Batched battle rules: many SMAC-like battles advanced at once in torch tensors.

:class:`Battle` owns the dynamic state of ``batch_size`` battles of one map (positions,
hit points, shields, weapon cooldowns, targets, step counters) and advances all of
them with a handful of tensor operations per step; there is no Python loop over
battles anywhere, and finished battles reset in place under a boolean mask.

One agent step is 8 game loops (about 0.36 s of game time at "faster" speed).
Within a step the rules are resolved simultaneously for both sides, so neither side
gets a first-move advantage:

1. orders: ally actions (SMAC's discrete actions) or the scripted AI become, per
   unit, a target to attack, a direction to move in, or "hold" (SMAC's stop);
2. movement: movers step ``speed * dt``; attackers out of reach walk toward their
   target (the game's behaviour for an attack order beyond weapon range);
3. attacks: units with a ready weapon and a target within reach fire; a holding
   unit fires at the nearest enemy within reach, as an idle StarCraft unit does;
4. damage: shields absorb first, armor reduces each hit that reaches hit points;
5. deaths, shield regeneration, reward, and the end of the battle.

Simplifications against StarCraft II (stated so that nobody is surprised): units
collide softly (overlaps are relaxed once per step, so crowds can still squeeze),
the field is an open rectangle, attacks land at once (no projectile travel), and when
several hits arrive in one step the shield absorbs them first as a whole.

The rules run unit-major (every tensor [units, ..., battles]: torch's CPU loops then run
along the battles) and, with ``Battle(compile=True)``, through ``torch.compile``; both give
the same trajectories bit for bit (README, *Speed*).

The scripted AI moves toward the other side and attacks an opponent in range. Which
one (``BattleConfig.enemy_ai``): ``"sticky"`` (the default, and the battle of every
shipped checkpoint) acquires the nearest and keeps it while it lives and stays in
sight; ``"nearest"`` re-chooses the nearest every step, as SMAC describes the game's
AI; ``"focus"`` the weakest by health plus shield, every step, so that its fire
converges. The two re-choosing AIs chase their last target while nobody is in range.
The README ("The scripted enemy") measures what each does to a trained team.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchrl_marl_attack.envs.eager_ops import eager_norm, eager_sqrt, eager_sum_last
from torchrl_marl_attack.envs.maps import MapSpec, get_map
from torchrl_marl_attack.envs.units import get_unit_type

__all__ = ["Battle", "BattleConfig", "ACTION_NAMES", "ENEMY_AIS", "GAME_LOOPS_PER_STEP", "action_name"]

GAME_LOOPS_PER_STEP = 8
GAME_LOOPS_PER_SECOND = 22.4
STEP_SECONDS = GAME_LOOPS_PER_STEP / GAME_LOOPS_PER_SECOND

NO_OP, STOP, MOVE_NORTH, MOVE_SOUTH, MOVE_EAST, MOVE_WEST = range(6)
N_ACTIONS_NO_ATTACK = 6
ACTION_NAMES = ("no-op", "stop", "move north", "move south", "move east", "move west")
_REACH_SLACK = 0.01
#: the scripted AI's targeting rules, see :class:`BattleConfig`
ENEMY_AIS = ("focus", "nearest", "sticky")
_MOVE_DIRECTIONS = ((0.0, 1.0), (0.0, -1.0), (1.0, 0.0), (-1.0, 0.0))  # N, S, E, W


@dataclass(frozen=True)
class BattleConfig:
    """SMAC's constants for features, masks and reward.

    Args:
        sight_range: units see (and observe) others closer than this.
        shoot_range: an attack action is available while the target is this close
            (SMAC uses one value for every unit type, melee included).
        move_amount: a move order targets a point this far away; a move is
            available when the point half as far is on the field.
        reward_death_value: reward per enemy killed, before scaling.
        reward_win: reward for winning, before scaling.
        reward_scale_rate: the largest possible episode return after scaling.
        scripted_allies: drive the allies with the scripted AI too (a mirror match
            for calibration); their actions are then ignored.
        absent_agents: allies that start every battle dead (a diagnostic: how well
            does the rest of the team do without them?).
        enemy_ai: how the scripted AI picks its target among the opponents in range,
            every step: ``"sticky"`` (default: keep the target while it lives and
            stays in sight), ``"nearest"``, or ``"focus"`` (the weakest by health plus
            shield, the nearer on a tie).
    """

    sight_range: float = 9.0
    shoot_range: float = 6.0
    move_amount: float = 2.0
    reward_death_value: float = 10.0
    reward_win: float = 200.0
    reward_scale_rate: float = 20.0
    scripted_allies: bool = False
    absent_agents: tuple[int, ...] = ()
    enemy_ai: str = "sticky"

    def __post_init__(self):
        if self.enemy_ai not in ENEMY_AIS:
            raise ValueError(f"enemy_ai must be one of {ENEMY_AIS}, got {self.enemy_ai!r}")


class Battle:
    """``batch_size`` battles of one map, stepped together.

    Args:
        map_name: a registered map name or a :class:`MapSpec`.
        batch_size: number of parallel battles (>= 1).
        device: torch device of every tensor.
        config: SMAC's constants, see :class:`BattleConfig`.
        seed: seed of the battle's own random generator (start positions only).
        compile: run the rules of :meth:`step` through ``torch.compile`` (inductor).
            The same trajectories bit for bit (the square roots and norms stay eager's
            kernels, :mod:`~torchrl_marl_attack.envs.eager_ops`; ``tests/test_battle.py``
            compares a compiled and an eager rollout); faster env steps on the CPU, most at
            tens to hundreds of battles (``python benchmarks/env_throughput.py --battle eager
            compiled``); the first step of each batch size compiles first (tens of seconds on
            2 cores). Default False.

    Example:
        >>> import torch
        >>> battle = Battle("3m", batch_size=4, seed=0)
        >>> battle.reset()
        >>> mask = battle.action_mask()          # [4, 3, 9] bool
        >>> actions = torch.ones(4, 3, dtype=torch.long)   # everyone stops
        >>> out = battle.step(actions)
        >>> sorted(out)
        ['reward', 'terminated', 'truncated', 'won']

    :meth:`step` checks the actions first (:meth:`check_actions`): an action the
    mask forbids, out of range, of the wrong shape or dtype raises before anything
    changes::

        >>> battle.step(torch.full((4, 3), 99))
        Traceback (most recent call last):
        ...
        ValueError: action 99 of agent 0 in battle 0 is out of range; valid actions are 0..8
    """

    def __init__(
        self,
        map_name: str | MapSpec = "2s3z",
        batch_size: int = 1,
        device: torch.device | str = "cpu",
        config: BattleConfig | None = None,
        seed: int | None = None,
        compile: bool = False,
    ):
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size (num_envs) must be an integer >= 1, got {batch_size!r}")
        if not isinstance(compile, bool):
            raise ValueError(f"compile must be True or False, got {compile!r}")
        self.map = get_map(map_name)
        self.config = config or BattleConfig()
        bad = [a for a in self.config.absent_agents if not 0 <= a < self.map.n_agents]
        if bad:
            raise ValueError(f"absent_agents {bad} are outside the team of {self.map.n_agents} agents")
        self.batch_size = batch_size
        self.device = torch.device(device)
        self.generator = torch.Generator(device=self.device)
        self.seed(0 if seed is None else seed)

        m = self.map
        self.n_agents, self.n_enemies = m.n_agents, m.n_enemies
        self.n_units = self.n_agents + self.n_enemies
        self.n_actions = m.n_actions
        units = [get_unit_type(n) for n in m.allies + m.enemies]
        f = dict(device=self.device, dtype=torch.float32)
        self.max_health = torch.tensor([u.health for u in units], **f)
        self.max_shield = torch.tensor([u.shield for u in units], **f)
        self.armor = torch.tensor([u.armor for u in units], **f)
        self.armored = torch.tensor([u.armored for u in units], **f)
        self.hits = torch.tensor([u.attacks for u in units], **f)
        self.hit_damage = torch.tensor([u.damage for u in units], **f)
        self.bonus_vs_armored = torch.tensor([u.bonus_vs_armored for u in units], **f)
        self.radius = torch.tensor([u.radius for u in units], **f)
        self.weapon_range = torch.tensor([u.weapon_range for u in units], **f)
        self.max_cooldown = torch.tensor([u.cooldown for u in units], **f)
        self.step_length = torch.tensor([u.speed * STEP_SECONDS for u in units], **f)
        self.shield_regen = torch.tensor([u.shield_regen_per_s * STEP_SECONDS for u in units], **f)
        self.shield_regen_delay = torch.tensor([u.shield_regen_delay_s / STEP_SECONDS for u in units], **f)
        self.type_index = torch.tensor([m.unit_types.index(n) for n in m.allies + m.enemies], device=self.device)
        # Centre-to-centre distance at which unit i can hit unit j.
        self.reach = self.weapon_range[:, None] + self.radius[:, None] + self.radius[None, :]
        self._min_gap = self.radius[:, None] + self.radius[None, :]
        self._eye = torch.eye(self.n_units, dtype=torch.bool, device=self.device)
        # antisymmetric unit vectors for pairs that stand on the same spot
        angle = torch.arange(self.n_units, device=self.device, dtype=torch.float32)
        tie = torch.stack([torch.cos(angle[:, None] - angle[None, :]), torch.sin(angle[:, None] - angle[None, :])], -1)
        self._tie_direction = torch.where((torch.arange(self.n_units, device=self.device)[:, None]
                                           > torch.arange(self.n_units, device=self.device)[None, :])[..., None], tie, -tie.transpose(0, 1))
        self.field_size = torch.tensor(m.size, **f)
        self.move_directions = torch.tensor(_MOVE_DIRECTIONS, **f)
        # The scaling that makes a perfect win return exactly reward_scale_rate.
        enemy_pool = self.max_health[self.n_agents:] + self.max_shield[self.n_agents:]
        self.enemy_pool = enemy_pool
        # static facts of the map as Python bools, so that feature code branches on
        # them without reading a tensor (a host sync, and a graph break under compile)
        self.ally_shield = bool(self.max_shield[: self.n_agents].max() > 0)
        self.enemy_shield = bool(self.max_shield[self.n_agents:].max() > 0)
        self.max_reward = float(
            enemy_pool.sum() + self.config.reward_death_value * self.n_enemies + self.config.reward_win
        )
        A = self.n_agents
        # other_allies[i]: the allies other than i, in agent order (observation order)
        self._other_allies = torch.tensor(
            [[j for j in range(A) if j != i] for i in range(A)], dtype=torch.long, device=self.device
        ).reshape(A, A - 1)
        self.spawn_centres = self._spawn_layout()
        self._allocate_state()
        self.compiled = compile
        # the rules of one step; compiled per Battle, so that its guards see one batch size
        self._rules = torch.compile(self._advance) if compile else self._advance

    # ------------------------------------------------------------------ set-up
    def seed(self, seed: int) -> None:
        """Seeds the battle's own generator; the global torch RNG is never used."""
        self.generator.manual_seed(int(seed))

    def _spawn_layout(self) -> torch.Tensor:
        """Start positions before jitter, [U, 2]: two facing columns, melee in front."""
        m = self.map
        w, h = m.size
        centres = []
        for side, names in ((0, m.allies), (1, m.enemies)):
            sign = -1.0 if side == 0 else 1.0  # allies on the west, enemies on the east
            melee = [get_unit_type(n).weapon_range < 1.0 for n in names]
            rows = {True: [i for i, x in enumerate(melee) if x], False: [i for i, x in enumerate(melee) if not x]}
            pos = [None] * len(names)
            for is_melee, members in rows.items():
                # The melee column stands 1.5 units closer to the enemy.
                x = w / 2 + sign * (m.spawn_gap / 2 + (0.0 if is_melee else 1.5))
                for k, i in enumerate(members):
                    y = h / 2 + (k - (len(members) - 1) / 2) * m.spawn_spacing
                    pos[i] = (x, y)
            centres.extend(pos)
        return torch.tensor(centres, device=self.device, dtype=torch.float32)

    def _allocate_state(self) -> None:
        B, U, A = self.batch_size, self.n_units, self.n_agents
        f = dict(device=self.device, dtype=torch.float32)
        self.pos = torch.zeros(B, U, 2, **f)
        self.health = torch.zeros(B, U, **f)
        self.shield = torch.zeros(B, U, **f)
        self.cooldown = torch.zeros(B, U, **f)
        self.since_damaged = torch.zeros(B, U, **f)
        self.alive = torch.zeros(B, U, dtype=torch.bool, device=self.device)
        self.ai_target = torch.full((B, U), -1, dtype=torch.long, device=self.device)
        self.fired_at = torch.full((B, U), -1, dtype=torch.long, device=self.device)
        self.enemy_damage_taken = torch.zeros(B, self.n_enemies, **f)
        self.last_action = torch.zeros(B, A, dtype=torch.long, device=self.device)
        self.steps = torch.zeros(B, dtype=torch.long, device=self.device)
        self.won = torch.zeros(B, dtype=torch.bool, device=self.device)
        self.finished = torch.zeros(B, dtype=torch.bool, device=self.device)
        self._distance_cache = None

    # ------------------------------------------------------------------ reset
    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Starts new battles where ``mask`` ([batch] bool) is True, everywhere if None.

        Random numbers are drawn for the whole batch on every call, so a seeded run
        is reproducible whatever battles happen to finish together.
        """
        B, U = self.batch_size, self.n_units
        jitter = torch.rand(B, U, 2, generator=self.generator, device=self.device) * 2 - 1
        start = self.spawn_centres + jitter * self.map.spawn_jitter
        if mask is None:
            mask = torch.ones(B, dtype=torch.bool, device=self.device)
        else:
            mask = mask.reshape(B).to(device=self.device, dtype=torch.bool)
        m1, m2 = mask[:, None], mask[:, None, None]
        self.pos = torch.where(m2, start, self.pos)
        self.health = torch.where(m1, self.max_health, self.health)
        self.shield = torch.where(m1, self.max_shield, self.shield)
        self.cooldown = torch.where(m1, 0.0, self.cooldown)
        self.since_damaged = torch.where(m1, 0.0, self.since_damaged)
        self.alive = self.alive | m1
        if self.config.absent_agents:
            gone = torch.zeros(U, dtype=torch.bool, device=self.device)
            gone[list(self.config.absent_agents)] = True
            out = m1 & gone
            self.alive = self.alive & ~out
            self.health = torch.where(out, 0.0, self.health)
            self.shield = torch.where(out, 0.0, self.shield)
        self.ai_target = torch.where(m1, -1, self.ai_target)
        self.fired_at = torch.where(m1, -1, self.fired_at)
        self.enemy_damage_taken = torch.where(m1, 0.0, self.enemy_damage_taken)
        self.last_action = torch.where(m1, 0, self.last_action)
        self.steps = torch.where(mask, 0, self.steps)
        self.won = self.won & ~mask
        self.finished = self.finished & ~mask

    # ------------------------------------------------------------------ queries
    def distances(self) -> torch.Tensor:
        """Centre-to-centre distances between all units, [B, U, U].

        Cached until the positions change (a new ``pos`` tensor, or an in-place
        write to it). Computed from explicit differences: ``cdist``'s
        matrix-product shortcut is not exact enough for reach tests at the boundary.
        """
        cached = self._distance_cache
        if cached is not None and cached[0] is self.pos and cached[1] == self.pos._version:
            return cached[2]
        dist = _pairwise_distances(self.pos)
        self._distance_cache = (self.pos, self.pos._version, dist)
        return dist

    def select(self, index: torch.Tensor) -> "BattleView":
        """A read-only view of the battles ``index`` (1-D long), for features of a subset."""
        return BattleView(self, index)

    def action_mask(self, dist: torch.Tensor | None = None) -> torch.Tensor:
        """SMAC's available actions for every ally, [B, n_agents, n_actions] bool.

        A dead ally has exactly one legal action, no-op. A live ally may stop, move
        where the point ``move_amount / 2`` away is on the field, and attack each
        live enemy within ``shoot_range``.
        """
        if dist is None:
            dist = self.distances()
        return battle_major(self.unit_major_action_mask(self.observer_distances(dist)))

    def observer_distances(self, dist: torch.Tensor | None = None) -> torch.Tensor:
        """Each ally's distances to every unit, unit-major: [n_agents, U, B] (``dist``: :meth:`distances`)."""
        if dist is None:
            dist = self.distances()
        return dist[:, : self.n_agents].permute(1, 2, 0).contiguous()

    def unit_major_action_mask(self, observer_dist: torch.Tensor) -> torch.Tensor:
        """:meth:`action_mask` unit-major, [n_agents, n_actions, B], from :meth:`observer_distances`.

        Why unit-major: torch's CPU loops run along the innermost dimension, and with the
        battles there every broadcast over agents and units runs whole rows (see :meth:`_advance`).
        """
        A, B = self.n_agents, self.batch_size
        alive = self.alive.t().contiguous()
        alive_a = alive[:A]
        x, y = self.pos[:, :A].permute(2, 1, 0)  # [A, B] each
        step = self.move_directions * (self.config.move_amount / 2)  # [4, 2], the probe's offsets
        px, py = x[:, None] + step[:, 0, None], y[:, None] + step[:, 1, None]  # [A, 4, B]
        mask = torch.empty(A, self.n_actions, B, dtype=torch.bool, device=self.device)
        mask[:, 0] = ~alive_a
        mask[:, 1] = alive_a
        mask[:, 2:6] = (px >= 0) & (px <= self.field_size[0]) & (py >= 0) & (py <= self.field_size[1]) & alive_a[:, None]
        mask[:, 6:] = (observer_dist[:, A:] <= self.config.shoot_range) & alive[None, A:] & alive_a[:, None]
        return mask

    # ------------------------------------------------------------------ step
    def check_actions(self, actions, mask: torch.Tensor | None = None, name: str = "actions") -> None:
        """Raises unless ``actions`` is one legal action per ally and battle.

        The one check of ally actions behind every entry point (:meth:`step`,
        ``CombatEnv``, the VMAS scenario). It refuses, naming the offending battle,
        agent and value and what is allowed:

        - ``TypeError``: not a tensor, or not an integer dtype (float, bool, complex);
        - ``ValueError``: a shape other than ``[batch_size, n_agents]``, an index
          outside ``0..n_actions-1``, or an action that ``mask`` forbids.

        With ``config.scripted_allies`` the actions are ignored by :meth:`step`, so
        only their form (type, dtype, shape, range) is checked, not the mask.

        Args:
            actions: ally actions, ``[batch_size, n_agents]`` integer action indices.
            mask: the action mask to check against, ``[batch_size, n_agents,
                n_actions]`` bool; None: :meth:`action_mask` of the current state
                (pass a cached mask to save recomputing it).
            name: how to call ``actions`` in the messages (e.g. a TensorDict key).

        Costs one device synchronisation (two with the mask check).
        """
        B, A, n = self.batch_size, self.n_agents, self.n_actions
        if not isinstance(actions, torch.Tensor):
            raise TypeError(f"{name} must be a tensor of integer action indices of shape {(B, A)}, "
                            f"got {type(actions).__name__}")
        if actions.dtype.is_floating_point or actions.dtype == torch.bool or actions.is_complex():
            raise TypeError(f"{name} must hold integer action indices (valid: 0..{n - 1}), got dtype {actions.dtype}; "
                            "pass categorical actions (for one-hot actions use argmax(-1))")
        if tuple(actions.shape) != (B, A):
            raise ValueError(f"{name} must have shape {(B, A)} (batch_size, n_agents), got {tuple(actions.shape)}")
        actions = actions.to(self.device)
        bad = (actions < 0) | (actions >= n)
        if bad.any():
            e, i = bad.nonzero()[0].tolist()
            raise ValueError(f"action {int(actions[e, i])} of agent {i} in battle {e} is out of range; "
                             f"valid actions are 0..{n - 1}")
        if self.config.scripted_allies:
            return
        if mask is None:
            mask = self.action_mask()
        legal = mask.gather(-1, actions.long()[..., None]).squeeze(-1)
        if not legal.all():
            e, i = (~legal).nonzero()[0].tolist()
            a = int(actions[e, i])
            allowed = ", ".join(f"{k} ({action_name(k)})" for k in mask[e, i].nonzero().flatten().tolist())
            raise ValueError(f"action {a} ({action_name(a)}) of agent {i} in battle {e} is not available "
                             f"(action mask allows [{allowed}]); sample actions under the action mask")

    def step(self, actions: torch.Tensor, validate: bool = True) -> dict[str, torch.Tensor]:
        """Advances every battle by one agent step.

        Args:
            actions: ally actions, ``[B, n_agents]`` integer action indices, legal
                under :meth:`action_mask`.
            validate: check ``actions`` with :meth:`check_actions` first (the
                default): bad actions raise ``TypeError``/``ValueError`` and nothing
                changes. ``validate=False`` is an explicit opt-out for callers that
                have checked already (``CombatEnv``, the VMAS scenario, the
                PettingZoo view) or that deliberately issue orders the mask does not
                offer (rule tests): the caller guarantees legal actions; illegal ones
                give undefined results (out-of-range ones may raise an IndexError or
                silently act as another order).

        Returns:
            a dict of [B] tensors: ``reward`` (scaled team reward), ``terminated``
            (one side wiped out), ``truncated`` (episode limit reached without a
            winner), ``won`` (every enemy dead while an ally lives).
        """
        if validate:
            self.check_actions(actions)
        return self._rules(actions)

    def _advance(self, actions: torch.Tensor) -> dict[str, torch.Tensor]:
        """The rules of one step (see :meth:`step`), on actions already checked."""
        A = self.n_agents
        # Unit-major: every tensor of the step is [U, ..., B], the battles innermost, and the
        # state is transposed back at the end. Why: torch's CPU loops run along the innermost
        # dimension; with the battles outermost every broadcast against a unit table, every
        # [side, other side] block and every reduction over units ran loops of 5-10 elements
        # (`python tools/eager_cpu_facts.py`). Each value is computed by the same
        # elementwise expression as before, so the results are bit for bit the same.
        x, y = self.pos[..., 0].t().contiguous(), self.pos[..., 1].t().contiguous()  # [U, B]
        alive = self.alive.t().contiguous()
        health, shield = self.health.t().contiguous(), self.shield.t().contiguous()
        cooldown, since_damaged = self.cooldown.t().contiguous(), self.since_damaged.t().contiguous()
        dist = _unit_major_distances(x, y)  # [U, U, B]
        target, move_x, move_y, hold = self._orders(actions, dist, x, y, alive, health, shield)

        # 2. movement (simultaneous, from the positions at the start of the step)
        safe_target = target.clamp(min=0)
        has_target = (target >= 0) & alive.gather(0, safe_target)
        t_dist, t_reach = self._to_target(dist, safe_target)
        approach = has_target & (t_dist > t_reach)
        # walk until just inside reach, so the attack lands despite rounding
        step_length, gap = self.step_length[:, None], t_dist.clamp(min=1e-6)
        approach_len = torch.minimum(step_length, t_dist - t_reach + _REACH_SLACK).clamp(min=0)
        new_x, new_y = (
            coord + _times_mask(_where(approach, (coord.gather(0, safe_target) - coord) / gap * approach_len, 0.0)
                                + move * step_length, alive)
            for coord, move in ((x, move_x), (y, move_y)))
        x, y = self._separate(new_x, new_y, alive)

        # 3. attacks, from the positions after movement; a unit's targets are always
        # opponents, so only the two [side, other side] blocks of distances matter
        dist = _unit_major_distances(x, y)
        # a holding unit picks the nearest live enemy within reach
        hold_target = torch.cat([self._nearest_in_reach(dist, alive, slice(0, A), slice(A, None)),
                                 self._nearest_in_reach(dist, alive, slice(A, None), slice(0, A))])
        target = _where(hold, hold_target, target)
        safe_target = target.clamp(min=0)
        t_dist, t_reach = self._to_target(dist, safe_target)
        target_in_reach = (target >= 0) & (t_dist <= t_reach) & alive.gather(0, safe_target)
        # cooldown: game loops until the weapon is ready, at the start of the step. A
        # weapon that becomes ready within this step's 8 loops fires then, and the
        # next shot is due max_cooldown loops later, so rates of fire are the game's.
        fire = alive & target_in_reach & (cooldown < GAME_LOOPS_PER_STEP)
        cooldown = _where(fire, cooldown + self.max_cooldown[:, None] - GAME_LOOPS_PER_STEP,
                          (cooldown - GAME_LOOPS_PER_STEP).clamp(min=0))
        fired_at = _where(fire, target, -1)

        # 4. damage: shields first, armor per hit on hit points
        hits_per_attack = self.hits[:, None]
        per_hit = self.hit_damage[:, None] + self.bonus_vs_armored[:, None] * self.armored[safe_target]
        raw = _where(fire, hits_per_attack * per_hit, 0.0)
        hits = _where(fire, hits_per_attack.expand_as(raw), 0.0)
        incoming = torch.zeros_like(health).scatter_add_(0, safe_target, raw)
        incoming_hits = torch.zeros_like(health).scatter_add_(0, safe_target, hits)
        absorbed = torch.minimum(shield, incoming)
        through = incoming - absorbed
        # hits that reach hit points, each reduced by armor (exact for one attacker)
        hits_through = torch.ceil(incoming_hits * through / incoming.clamp(min=1e-6) - 1e-4).clamp(min=0)
        health_loss = torch.minimum((through - self.armor[:, None] * hits_through).clamp(min=0), health)
        shield = shield - absorbed
        health = health - health_loss
        damaged = incoming > 0

        # 5. deaths, shield regeneration
        died = alive & (health <= 0)
        alive = alive & ~died
        health, shield, cooldown = (_where(alive, v, 0.0) for v in (health, shield, cooldown))
        since_damaged = _where(damaged, 0.0, since_damaged + 1)
        regen = alive & (since_damaged >= self.shield_regen_delay[:, None])
        shield = _where(regen, torch.minimum(shield + self.shield_regen[:, None], self.max_shield[:, None]), shield)

        # the battle-major state again
        self.pos = torch.stack([x.t(), y.t()], -1)
        self.alive = alive.t().contiguous()
        self.health, self.shield = health.t().contiguous(), shield.t().contiguous()
        self.cooldown, self.since_damaged = cooldown.t().contiguous(), since_damaged.t().contiguous()
        self.fired_at = fired_at.t().contiguous()

        # reward: damage to enemies counted up to each enemy's pool, so that
        # regenerated shields cannot push a perfect win above reward_scale_rate
        before = self.enemy_damage_taken.clamp(max=self.enemy_pool)
        self.enemy_damage_taken = self.enemy_damage_taken + (absorbed + health_loss)[A:].t()
        dealt = (self.enemy_damage_taken.clamp(max=self.enemy_pool) - before).sum(-1)
        kills = died[A:].sum(0)
        allies_alive = alive[:A].any(0)
        enemies_alive = alive[A:].any(0)
        won = allies_alive & ~enemies_alive
        cfg = self.config
        reward = dealt + cfg.reward_death_value * kills + cfg.reward_win * won
        reward = reward.clamp(min=0) * (cfg.reward_scale_rate / self.max_reward)
        # a battle that had already ended (and was not reset) earns nothing more
        reward = torch.where(self.finished, 0.0, reward)

        self.steps = self.steps + 1
        self.last_action = torch.where(self.alive[:, :A], actions, NO_OP) if not cfg.scripted_allies else self.last_action
        terminated = ~allies_alive | ~enemies_alive
        truncated = ~terminated & (self.steps >= self.map.episode_limit)
        self.won = won
        self.finished = terminated | truncated
        return {"reward": reward, "terminated": terminated, "truncated": truncated, "won": won}

    def _to_target(self, dist: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Each unit's distance to ``target`` ([U, B], a unit index) and the distance it can hit it from."""
        return dist.gather(1, target[:, None]).squeeze(1), self.reach.gather(1, target)

    def _nearest_in_reach(self, dist: torch.Tensor, alive: torch.Tensor, rows: slice, opponents: slice) -> torch.Tensor:
        """For the units ``rows``: the nearest live unit of ``opponents`` within weapon reach, or -1, [rows, B]."""
        d = dist[rows, opponents]
        in_reach = (d <= self.reach[rows, opponents, None]) & alive[None, opponents]
        nearest_val, nearest = _first_min(_where(in_reach, d, torch.inf))
        return _where(torch.isfinite(nearest_val), nearest + opponents.start, -1)

    def _separate(self, x: torch.Tensor, y: torch.Tensor, alive: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Pushes overlapping live units apart (half the overlap each), then clips to the field.

        StarCraft units collide; one relaxation pass per step keeps them from
        stacking on one spot, which would otherwise concentrate fire unnaturally.
        Unit-major x and y planes [U, B] in and out.
        """
        dx = x[:, None] - x[None]  # [U, U, B], from j to i
        dy = y[:, None] - y[None]
        dist = _sqrt(dx * dx + dy * dy)
        both_alive = alive[:, None] & alive[None]
        overlap = _where(self._eye[..., None], 0.0, _times_mask((self._min_gap[..., None] - dist).clamp(min=0), both_alive))
        apart = dist > 1e-6
        weight = _where(apart, overlap / dist.clamp(min=1e-6), 0.0)
        push_x, push_y = _sum_over_units(weight * dx), _sum_over_units(weight * dy)
        tied = _times_mask(overlap, ~apart)
        # units on the very same spot separate along a fixed direction
        push_x, push_y = _tie_push(tied, self._tie_direction, push_x, push_y)
        zero = torch.zeros_like(self.field_size)
        return tuple(torch.minimum(torch.maximum(coord + 0.5 * push, zero[k]), self.field_size[k])
                     for k, (coord, push) in enumerate(((x, push_x), (y, push_y))))

    # ------------------------------------------------------------------ orders
    def _orders(self, actions, dist, x, y, alive, health, shield):
        """Per-unit orders, unit-major: (target unit or -1, move x, move y, hold), each [U, B]."""
        A = self.n_agents
        enemy = self._scripted_orders(dist, x, y, alive, health, shield, slice(A, None), slice(0, A))
        ai_target = self.ai_target.t()
        if self.config.scripted_allies:
            ally = self._scripted_orders(dist, x, y, alive, health, shield, slice(0, A), slice(A, None))
            ai_target = torch.cat([ally[0], enemy[0]])
        else:
            actions = actions.to(self.device).long().t()
            attack = actions >= N_ACTIONS_NO_ATTACK
            is_move = (actions >= MOVE_NORTH) & (actions <= MOVE_WEST)
            move = self.move_directions[(actions - MOVE_NORTH).clamp(0, 3)] * is_move[..., None]
            ally = (_where(attack, actions - N_ACTIONS_NO_ATTACK + A, -1), move[..., 0], move[..., 1], actions == STOP)
            # allies that the AI does not drive keep ai_target -1
            ai_target = torch.cat([ai_target[:A], enemy[0]])
        self.ai_target = ai_target.t().contiguous()
        return tuple(torch.cat(pair) for pair in zip(ally, enemy))

    def _scripted_orders(self, dist, x, y, alive, health, shield, rows: slice, opponents: slice):
        """The built-in AI of the units ``rows`` (one side) against ``opponents`` (the other).

        Attacks the weakest (``"focus"``) or nearest (``"nearest"``) opponent within
        shooting range; with none in range chases its last target while it lives and
        stays in sight, else walks toward the nearest live opponent. ``"sticky"``
        keeps the last target even when another opponent is in range.

        Works on the [rows, opponents] block of the unit-major distances only (a quarter
        of the pairs): a unit's own side never enters its choice. Returns (target as a
        unit index or -1, move x, move y, hold) of the rows, each [rows, B].
        """
        cfg = self.config
        first = opponents.start
        d = dist[rows, opponents]  # [R, C, B]
        mine = alive[rows]
        opponent_alive = alive[None, opponents]
        # acquire within the range an agent's attack action has, so that the AI
        # and the agents engage on equal terms
        acquirable = opponent_alive & (d <= cfg.shoot_range)
        if cfg.enemy_ai == "focus":  # the weakest (health + shield) in range, the nearer on a tie
            score = (health + shield)[None, opponents] + 1e-3 * d
        else:
            score = d
        best_val, best = _first_min(_where(acquirable, score, torch.inf))
        target = _where(torch.isfinite(best_val), best + first, -1)
        # an attack order persists: a live target still in sight is chased when nobody
        # is in range ("focus", "nearest"), or kept whatever else is in range ("sticky");
        # the AI's targets are always opponents (or -1)
        current = self.ai_target[:, rows].t()
        held = (current - first).clamp(min=0)
        keep = (current >= 0) & alive[opponents].gather(0, held) & (d.gather(1, held[:, None]).squeeze(1) < cfg.sight_range)
        if cfg.enemy_ai != "sticky":
            keep = keep & (target < 0)
        target = _where(keep, current, target)
        target = _where(mine, target, -1)
        # with nobody in sight, walk toward the nearest live opponent (the game's AI
        # knows where the other side is); this also ends battles of survivors
        hunt_val, hunt = _first_min(_where(opponent_alive, d, torch.inf))
        goal = hunt + first
        to_goal = torch.stack([x.gather(0, goal) - x[rows], y.gather(0, goal) - y[rows]], -1)  # [R, B, 2]
        goal_dist = eager_norm(to_goal) if torch.compiler.is_compiling() else to_goal.norm(dim=-1)
        walking = (target < 0) & torch.isfinite(hunt_val) & mine
        # unit direction, shortened on the last stretch so that units stop at the goal
        span = torch.maximum(goal_dist, self.step_length[rows, None])
        move_x, move_y = (_where(walking, to_goal[..., k] / span, 0.0) for k in (0, 1))
        hold = (target < 0) & ~walking
        return target, move_x, move_y, hold


def action_name(action: int) -> str:
    """Human-readable name of a SMAC action index: ``"stop"``, ``"attack enemy 2"``, ..."""
    if 0 <= action < N_ACTIONS_NO_ATTACK:
        return ACTION_NAMES[action]
    return f"attack enemy {action - N_ACTIONS_NO_ATTACK}"


def _sqrt(x: torch.Tensor) -> torch.Tensor:
    """``x.sqrt()``, eager's kernel also when compiled (see :mod:`~torchrl_marl_attack.envs.eager_ops`)."""
    return eager_sqrt(x) if torch.compiler.is_compiling() else x.sqrt()


def _unit_major_distances(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Unit-major planes x, y [U, B] -> [U, U, B] distances, by :func:`_pairwise_distances`' formula."""
    dx = x[:, None] - x[None]
    dy = y[:, None] - y[None]
    return _sqrt(dx * dx + dy * dy)


# Why not torch.where, float * bool and min(dim) in the unit-major step: on the CPU (torch
# 2.13) they run unvectorised loops, 1.7, 0.4 and 1.2 ms per 400k floats against 0.1 ms for
# an add (`python tools/eager_cpu_facts.py`); the same selections made with integer bit
# masks, and the minimum from amin, are vectorised and give the very same bits. Other devices
# and dtypes use torch's own ops.
_SAME_SIZE_INT = {torch.float32: torch.int32, torch.float64: torch.int64, torch.int64: torch.int64,
                  torch.int32: torch.int32}


#: Python numbers as 0-d integer tensors of their bits, by (value, dtype, device)
_SCALAR_BITS: dict = {}
#: below this many elements torch's own where and multiply are as fast (one op each)
_BIT_MASK_MIN_NUMEL = 8192


def _where(cond: torch.Tensor, a, b) -> torch.Tensor:
    """``torch.where(cond, a, b)`` bit for bit, vectorised on the CPU; ``a``, ``b``: tensors of one dtype or numbers."""
    ref = a if isinstance(a, torch.Tensor) else b
    if (torch.compiler.is_compiling() or not isinstance(ref, torch.Tensor) or ref.device.type != "cpu"
            or max(cond.numel(), ref.numel()) < _BIT_MASK_MIN_NUMEL or ref.dtype not in _SAME_SIZE_INT
            or any(v.dtype != ref.dtype if isinstance(v, torch.Tensor) else
                   isinstance(v, float) and not ref.dtype.is_floating_point for v in (a, b))):
        return torch.where(cond, a, b)  # compiled code, other devices, small tensors, type promotions: torch's
    ints = _SAME_SIZE_INT[ref.dtype]
    keep = cond.to(ints).neg_()  # all ones where cond holds
    a_bits, b_bits = (_bits(v, ref.dtype, ints, ref.device) for v in (a, b))
    if a_bits is None and b_bits is None:
        return torch.where(cond, a, b)
    if a_bits is None:
        out = b_bits & ~keep
    elif b_bits is None:
        out = a_bits & keep
    else:
        out = (a_bits & keep) | (b_bits & ~keep)
    return out.view(ref.dtype)


def _bits(value, dtype: torch.dtype, ints: torch.dtype, device: torch.device) -> torch.Tensor | None:
    """A tensor, or a Python number as a 0-d tensor of ``dtype``, viewed as integers; None for the number +0."""
    if isinstance(value, torch.Tensor):
        return value.view(ints)
    if value == 0 and math.copysign(1.0, value) > 0:
        return None
    key = (value, dtype, device)
    if key not in _SCALAR_BITS:
        _SCALAR_BITS[key] = torch.tensor(value, dtype=dtype, device=device).view(ints)
    return _SCALAR_BITS[key]


def _times_mask(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``x * mask`` bit for bit for finite float ``x`` and bool ``mask`` (zeros keep x's sign), vectorised on the CPU."""
    if (torch.compiler.is_compiling() or x.device.type != "cpu" or x.dtype not in (torch.float32, torch.float64)
            or x.numel() < _BIT_MASK_MIN_NUMEL):
        return x * mask
    ints = _SAME_SIZE_INT[x.dtype]
    keep = mask.to(ints).neg_() | torch.iinfo(ints).min  # all ones, or the sign bit only
    return (x.view(ints) & keep).view(x.dtype)


@torch.compiler.disable
def _tie_push(tied, tie_direction, push_x, push_y):
    """The push of units on the very same spot (rare), added to ``push_x``, ``push_y`` [U, B].

    Summed battle-major, as before the step was unit-major, and eager also in a compiled
    step (a data-dependent branch; its sum in eager's order)."""
    if not bool(tied.any()):
        return push_x, push_y
    tie = (tied.permute(2, 0, 1).contiguous()[..., None] * tie_direction).sum(2)  # [B, U, 2]
    return push_x + tie[..., 0].t(), push_y + tie[..., 1].t()


def _first_min(values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``values.min(1)`` of [R, C, B] (no NaN): the minimum and the first index holding it.

    ``min(dim)`` itself where it is cheap (small tensors, other devices); from ``amin``
    where it is not (its index search is an unvectorised loop on the CPU)."""
    if not torch.compiler.is_compiling() and (values.device.type != "cpu" or values.numel() < _BIT_MASK_MIN_NUMEL):
        return values.min(1)
    low = values.amin(1)
    columns = values.shape[1]
    offset = torch.arange(columns, device=values.device, dtype=torch.int32)[:, None] - columns
    first = ((values == low[:, None]).to(torch.int32) * offset).amin(1) + columns
    return low, first.long()


#: the float lanes of torch's vectorised innermost sum, by CPU capability, where
#: tools/eager_cpu_facts.py verified the order below (others use torch's sum)
_INNER_SUM_LANES = {"AVX2": 8}
_CAPABILITY = torch.backends.cpu.get_cpu_capability()


def _sum_over_units(t: torch.Tensor) -> torch.Tensor:
    """[U, U, B] -> [U, B], summed over dim 1 bit for bit as ``t.permute(2, 0, 1).sum(2)``.

    Torch sums an innermost dimension of n >= lanes (8 for AVX2) floats as: the
    elements past the last full vector first, then each lane's own sum in lane order;
    over 5 vectors it adds in more accumulators. Where that order is not verified, the
    battle-major sum itself (a transposing copy), eager's kernel also in a compiled step
    (inductor sums in its own order: on AVX512 a compiled battle diverged from the eager one
    before this, ``tests/test_battle.py``).
    """
    n = t.shape[1]
    lanes = _INNER_SUM_LANES.get(_CAPABILITY) if t.device.type == "cpu" else None
    if lanes is None or not lanes <= n < 5 * lanes or (not torch.compiler.is_compiling()
                                                         and t.numel() < _BIT_MASK_MIN_NUMEL):
        per_battle = t.permute(2, 0, 1).contiguous()
        total = eager_sum_last(per_battle) if torch.compiler.is_compiling() else per_battle.sum(2)
        return total.t()
    full = n // lanes * lanes
    vector = [t[:, k] for k in range(lanes)]
    for start in range(lanes, full, lanes):
        vector = [v + t[:, start + k] for k, v in enumerate(vector)]
    total = torch.zeros_like(t[:, 0])
    for k in range(full, n):
        total = total + t[:, k]
    for v in vector:
        total = total + v
    return total


def battle_major(t: torch.Tensor) -> torch.Tensor:
    """A unit-major [n, k, B] tensor as [B, n, k], by one 2-D transposing copy (about 4x a plain copy's time)."""
    n, k, B = t.shape
    return torch.empty(B, n * k, dtype=t.dtype, device=t.device).copy_(t.reshape(n * k, B).t()).view(B, n, k)


def _pairwise_distances(pos: torch.Tensor) -> torch.Tensor:
    """[B, U, 2] -> [B, U, U] Euclidean distances, on x and y planes."""
    x, y = pos[..., 0], pos[..., 1]
    dx = x[:, :, None] - x[:, None, :]
    dy = y[:, :, None] - y[:, None, :]
    return _sqrt(dx * dx + dy * dy)


class BattleView:
    """The battles ``index`` of a :class:`Battle`, read-only: what feature functions need.

    Dynamic state is sliced once; static unit tables come from the battle. Used to
    compute observations of just the battles that were reset.
    """

    _DYNAMIC = ("pos", "health", "shield", "cooldown", "since_damaged", "alive", "last_action", "won")

    def __init__(self, battle: Battle, index: torch.Tensor):
        self._battle = battle
        for name in self._DYNAMIC:
            setattr(self, name, getattr(battle, name)[index])
        self.batch_size = int(index.numel())
        self._distance_cache = None

    def __getattr__(self, name):  # static tables (max_health, radius, map, config, ...)
        return getattr(self._battle, name)

    distances = Battle.distances
    action_mask = Battle.action_mask
    observer_distances = Battle.observer_distances
    unit_major_action_mask = Battle.unit_major_action_mask
