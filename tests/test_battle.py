"""Battle rules: damage, shields, armor, cooldowns, reach, masks, reward, resets."""

import pytest
import torch

from torchrl_marl_attack.envs.battle import Battle, BattleConfig
from torchrl_marl_attack.envs.maps import MapSpec

STOP = 1


def isolate(battle: Battle, placements: dict[int, tuple[float, float]]) -> None:
    """Keeps only the listed units alive, at the given positions; the rest are dead."""
    battle.reset()
    keep = torch.zeros(battle.n_units, dtype=torch.bool)
    for u, (x, y) in placements.items():
        battle.pos[:, u] = torch.tensor([x, y])
        keep[u] = True
    battle.alive[:] = keep
    battle.health = torch.where(battle.alive, battle.health, 0.0)
    battle.shield = torch.where(battle.alive, battle.shield, 0.0)


def actions(battle: Battle, **per_agent) -> torch.Tensor:
    """Stop for live agents, no-op for dead ones, overridden by agent index -> action."""
    a = torch.where(battle.alive[:, : battle.n_agents], STOP, 0)
    for i, act in per_agent.items():
        a[:, int(i[1:])] = act
    return a


def test_stalker_hits_zealot_shield_first_without_armor():
    b = Battle("2s3z", batch_size=1)
    zealot = b.n_agents + 2  # enemy 2 is a Zealot
    isolate(b, {0: (10.0, 16.0), zealot: (15.0, 16.0), 2: (2.0, 2.0)})
    b.step(actions(b, a0=6 + 2))
    # 13 damage, no bonus (light target), absorbed by the shield at shield armor 0
    assert b.shield[0, zealot].item() == pytest.approx(50 - 13)
    assert b.health[0, zealot].item() == pytest.approx(100)
    assert b.fired_at[0, 0].item() == zealot


def test_stalker_bonus_vs_armored_and_armor_after_shields():
    b = Battle("2s3z", batch_size=1)
    stalker = b.n_agents  # enemy 0 is a Stalker
    isolate(b, {0: (10.0, 16.0), stalker: (15.0, 30.0), 2: (2.0, 2.0)})
    b.pos[0, stalker] = torch.tensor([15.0, 16.0])
    b.shield[0, stalker] = 5.0
    b.step(actions(b, a0=6 + 0))
    # 13 + 5 bonus = 18: 5 absorbed by the shield, 13 through, minus 1 armor
    assert b.shield[0, stalker].item() == pytest.approx(0.0)
    assert b.health[0, stalker].item() == pytest.approx(80 - 12)


def test_zealot_two_hits_each_reduced_by_armor():
    b = Battle("2s3z", batch_size=1)
    ally_zealot, enemy_stalker = 2, b.n_agents
    isolate(b, {ally_zealot: (10.0, 16.0), enemy_stalker: (11.0, 16.0)})
    b.shield[0, enemy_stalker] = 0.0
    b.step(actions(b, a2=6 + 0))
    # 2 hits of 8, armor 1 each; the enemy Stalker also fires back at the Zealot
    assert b.health[0, enemy_stalker].item() == pytest.approx(80 - 14)
    assert b.shield[0, ally_zealot].item() == pytest.approx(50 - 13)


def test_weapon_cooldown_gives_the_game_rate_of_fire():
    b = Battle("2s3z", batch_size=1)
    zealot = b.n_agents + 2
    isolate(b, {0: (10.0, 16.0), zealot: (16.5, 16.0)})  # in the Stalker's reach (7.125), out of the Zealot's
    b.max_health[zealot] = 1e6  # keep the target alive
    b.health[0, zealot] = 1e6
    shots = []
    for t in range(35):
        b.pos[0, zealot] = torch.tensor([16.5, 16.0])  # pin the Zealot (it walks toward the Stalker)
        b.step(actions(b, a0=6 + 2), validate=False)  # beyond the mask's shoot_range, within reach
        shots.append(b.fired_at[0, 0].item() == zealot)
    # 35 game loops of cooldown at 8 loops per step: 8 shots in 35 steps
    assert sum(shots) == 8
    gaps = [j - i for i, j in zip([k for k, s in enumerate(shots) if s], [k for k, s in enumerate(shots) if s][1:])]
    assert set(gaps) <= {4, 5}


def test_melee_unit_walks_to_its_target_before_striking():
    b = Battle("2s3z", batch_size=1)
    ally_zealot, enemy_zealot = 2, b.n_agents + 2
    isolate(b, {ally_zealot: (10.0, 16.0), enemy_zealot: (15.0, 16.0)})
    start = b.pos[0, ally_zealot, 0].item()
    b.step(actions(b, a2=6 + 2))
    moved = b.pos[0, ally_zealot, 0].item() - start
    assert moved == pytest.approx(3.15 * 8 / 22.4, rel=1e-4)  # a full step of Zealot speed
    assert b.fired_at[0, ally_zealot].item() == -1  # still out of reach
    for _ in range(4):
        b.step(actions(b, a2=6 + 2))
    assert (b.shield[0, enemy_zealot] < 50).item()


def test_action_mask_rules():
    b = Battle("2s3z", batch_size=1)
    A = b.n_agents
    isolate(b, {0: (10.0, 16.0), 1: (0.5, 16.0), A + 0: (15.9, 16.0), A + 1: (16.1, 16.0), A + 2: (12.0, 16.0)})
    b.alive[0, A + 2] = False  # a dead enemy within range
    mask = b.action_mask()[0]
    assert mask[0].tolist()[:6] == [False, True, True, True, True, True]
    assert mask[0, 6].item() is True  # distance 5.9 <= 6
    assert mask[0, 7].item() is False  # distance 6.1 > 6
    assert mask[0, 8].item() is False  # dead enemy
    assert mask[1, 5].item() is False  # move west would leave the field at x = 0.5
    dead = mask[2]  # a dead ally: no-op only
    assert dead.tolist() == [True] + [False] * (b.n_actions - 1)
    assert mask.any(-1).all()


def test_stop_holds_position_and_returns_fire():
    b = Battle("2s3z", batch_size=1)
    enemy_zealot = b.n_agents + 2
    isolate(b, {0: (10.0, 16.0), enemy_zealot: (16.0, 16.0)})
    before = b.pos[0, 0].clone()
    b.step(actions(b))  # stop
    assert torch.equal(b.pos[0, 0], before)
    assert b.fired_at[0, 0].item() == enemy_zealot  # an idle unit fires at what is in reach


def test_reward_counts_damage_kills_and_win_scaled_to_twenty():
    b = Battle("2s3z", batch_size=1)
    assert b.max_reward == pytest.approx(2 * 160 + 3 * 150 + 10 * 5 + 200)
    A = b.n_agents
    isolate(b, {0: (10.0, 16.0), A + 2: (16.5, 16.0)})  # the last enemy, a Zealot
    total = 0.0
    for _ in range(200):
        b.pos[0, A + 2] = torch.tensor([16.5, 16.0])  # pinned: out of its reach, in the Stalker's
        total += b.step(actions(b, a0=6 + 2), validate=False)["reward"].item()  # beyond the mask's shoot_range
        if not b.alive[0, A + 2]:
            break
    assert b.won[0].item()
    # its pool (150, regenerated shields not counted twice) + one kill + the win
    assert total == pytest.approx((150 + 10 + 200) * 20 / b.max_reward, abs=1e-4)


def test_won_battles_return_exactly_twenty():
    from torchrl_marl_attack import make_env
    from torchrl_marl_attack.evaluation import evaluate
    from torchrl_marl_attack.modules import FocusFirePolicy

    env = make_env("2s3z", num_envs=64, seed=0)
    result = evaluate(env, FocusFirePolicy.for_env(env))
    assert result.won.any()
    assert torch.allclose(result.returns[result.won], torch.tensor(20.0), atol=1e-3)
    assert (result.returns[~result.won] < 20.0).all()
    assert (result.returns >= 0).all()


def test_masked_reset_leaves_other_battles_untouched():
    b = Battle("2s3z", batch_size=4, seed=0)
    b.reset()
    for _ in range(10):
        b.step(torch.multinomial(b.action_mask().flatten(0, 1).float(), 1).view(4, -1))
    before = {k: getattr(b, k).clone() for k in ("pos", "health", "shield", "cooldown", "alive", "steps", "last_action")}
    mask = torch.tensor([False, True, False, False])
    b.reset(mask)
    for k, v in before.items():
        now = getattr(b, k)
        assert torch.equal(now[~mask], v[~mask]), k
    assert b.steps[1].item() == 0
    assert torch.equal(b.health[1], b.max_health)
    assert b.alive[1].all()


def test_episode_limit_is_a_truncation():
    spec = MapSpec("tiny_limit", allies=("marine",), enemies=("marine",), episode_limit=3, spawn_gap=20.0)
    b = Battle(spec, batch_size=2, seed=0)
    b.reset()
    outs = [b.step(torch.ones(2, 1, dtype=torch.long)) for _ in range(3)]
    assert not outs[1]["truncated"].any()
    assert outs[2]["truncated"].all() and not outs[2]["terminated"].any()


def test_mirror_match_is_symmetric_in_expectation():
    b = Battle("2s3z", batch_size=400, seed=3, config=BattleConfig(scripted_allies=True))
    b.reset()
    won = torch.zeros(400, dtype=torch.bool)
    lost = torch.zeros(400, dtype=torch.bool)
    done = torch.zeros(400, dtype=torch.bool)
    while not done.all():
        out = b.step(torch.zeros(400, b.n_agents, dtype=torch.long))
        allies_dead = ~b.alive[:, : b.n_agents].any(-1)
        enemies_alive = b.alive[:, b.n_agents :].any(-1)
        won |= out["won"] & ~done
        lost |= allies_dead & enemies_alive & ~done
        done |= out["terminated"] | out["truncated"]
    # a fair scenario: the two sides win about as often (binomial noise at n=400)
    assert abs(won.float().mean() - lost.float().mean()) < 0.12


def test_start_positions_are_seeded_and_differ_between_battles():
    a, b = Battle("2s3z", batch_size=3, seed=7), Battle("2s3z", batch_size=3, seed=7)
    a.reset(), b.reset()
    assert torch.equal(a.pos, b.pos)
    assert not torch.equal(a.pos[0], a.pos[1])
    c = Battle("2s3z", batch_size=3, seed=8)
    c.reset()
    assert not torch.equal(a.pos, c.pos)


def test_units_do_not_stack():
    b = Battle("2s3z", batch_size=1)
    isolate(b, {2: (10.0, 16.0), 3: (10.0, 16.0)})
    b.step(actions(b))
    gap = (b.pos[0, 2] - b.pos[0, 3]).norm().item()
    assert gap > 0.5  # pushed apart (radii 0.5 + 0.5)


def test_a_finished_battle_earns_nothing_more():
    b = Battle("2s3z", batch_size=1)
    A = b.n_agents
    isolate(b, {0: (10.0, 16.0), A + 2: (16.5, 16.0)})
    for _ in range(200):
        b.pos[0, A + 2] = torch.tensor([16.5, 16.0])
        out = b.step(actions(b, a0=6 + 2), validate=False)  # beyond the mask's shoot_range, within reach
        if out["terminated"].item():
            break
    assert b.won[0].item()
    after = b.step(actions(b))
    assert after["reward"].item() == 0.0 and after["terminated"].item()


@pytest.mark.parametrize("enemy_ai, expected", [("nearest", 0), ("focus", 1), ("sticky", 0)])
def test_focus_ai_attacks_the_weakest_in_range(enemy_ai, expected):
    b = Battle("2s3z", batch_size=1, config=BattleConfig(enemy_ai=enemy_ai))
    enemy = b.n_agents
    isolate(b, {enemy: (15.0, 16.0), 0: (12.0, 16.0), 1: (10.0, 16.0)})  # both in range, 0 nearer
    b.shield[0, 1], b.health[0, 1] = 0.0, 10.0  # 1 weaker
    b.step(actions(b))
    assert b.ai_target[0, enemy].item() == expected


@pytest.mark.parametrize("enemy_ai, expected", [("nearest", 1), ("focus", 1), ("sticky", 0)])
def test_scripted_ai_retargets_each_step_unless_sticky(enemy_ai, expected):
    b = Battle("2s3z", batch_size=1, config=BattleConfig(enemy_ai=enemy_ai))
    enemy = b.n_agents  # enemy 0, a Stalker
    isolate(b, {enemy: (15.0, 16.0), 0: (10.5, 16.0), 1: (2.0, 2.0)})
    b.step(actions(b))
    assert b.ai_target[0, enemy].item() == 0
    b.pos[0, 1] = torch.tensor([13.0, 16.0])  # ally 1 comes nearer, weaker; ally 0 stays in range
    b.shield[0, 1], b.health[0, 1] = 0.0, 10.0
    b.step(actions(b))
    assert b.ai_target[0, enemy].item() == expected


def test_scripted_ai_chases_its_target_out_of_range_while_in_sight():
    b = Battle("2s3z", batch_size=1, config=BattleConfig(enemy_ai="focus"))
    enemy = b.n_agents
    isolate(b, {enemy: (15.0, 16.0), 0: (10.5, 16.0)})
    b.step(actions(b))
    b.pos[0, 0] = torch.tensor([7.5, 16.0])  # 7.5 away: out of shooting range (6), in sight (9)
    x = b.pos[0, enemy, 0].item()
    b.step(actions(b))
    assert b.ai_target[0, enemy].item() == 0
    assert b.pos[0, enemy, 0].item() < x  # walking toward it


@pytest.mark.parametrize("scripted_allies", [False, True])
def test_the_scripted_ai_targets_only_for_the_units_it_drives(scripted_allies):
    # the AI runs for the enemies (and, in a mirror match, the allies) only: an ally that a
    # policy drives has no AI target, whatever is in range
    b = Battle("2s3z", batch_size=1, config=BattleConfig(scripted_allies=scripted_allies))
    enemy = b.n_agents
    isolate(b, {enemy: (15.0, 16.0), 0: (12.0, 16.0)})
    b.step(actions(b))
    assert b.ai_target[0, enemy].item() == 0
    assert b.ai_target[0, 0].item() == (enemy if scripted_allies else -1)


def test_unknown_enemy_ai_is_refused():
    with pytest.raises(ValueError, match="enemy_ai must be one of"):
        BattleConfig(enemy_ai="smart")


# ---------------------------------------------------------------- the unit-major step's helpers
# Each must give torch's own result bit for bit: the battle's trajectories depend on it.

def _bits(t: torch.Tensor) -> torch.Tensor:
    return t.contiguous().view(torch.int32) if t.dtype == torch.float32 else t


@pytest.mark.parametrize("seed", range(3))
def test_bit_mask_selections_equal_torch_where_and_mask_products(seed):
    from torchrl_marl_attack.envs.battle import _times_mask, _where

    g = torch.Generator().manual_seed(seed)
    a = torch.randn(10, 10, 128, generator=g).mul_(5).masked_fill_(torch.rand(10, 10, 128, generator=g) < 0.1, -0.0)
    b = torch.randn(10, 10, 128, generator=g)
    cond = torch.rand(10, 10, 128, generator=g) < 0.4
    row = cond[:1]  # broadcast
    longs = torch.randint(-1, 10, (10, 128 * 10), generator=g)
    cases = [(cond, a, b), (cond, a, 0.0), (cond, 0.0, b), (cond, a, torch.inf), (row, a, -0.0), (row, 2.5, b),
             (cond[0], longs[:, :128], -1), (cond[0], -1, longs[:, :128]), (cond[0], longs[:, :128], 0)]
    for c, x, y in cases:
        ours, theirs = _where(c, x, y), torch.where(c, x, y)
        assert ours.dtype == theirs.dtype and ours.shape == theirs.shape
        assert torch.equal(_bits(ours), _bits(theirs)), (c.shape, type(x), type(y))
    for m in (cond, row):
        assert torch.equal(_bits(_times_mask(a, m)), _bits(a * m))  # zeros keep the sign, as a product's


def test_first_min_and_the_sum_over_units_equal_torch_min_and_sum():
    from torchrl_marl_attack.envs.battle import _first_min, _sum_over_units

    g = torch.Generator().manual_seed(0)
    for units in (3, 5, 6, 10, 16, 17, 40):
        # few distinct values, so that ties are common; infinities as the battle's "nobody"
        values = torch.randint(0, 4, (units, units, 300), generator=g).float()
        values[torch.rand(values.shape, generator=g) < 0.2] = torch.inf
        low, first = _first_min(values)
        expected = values.min(1)
        assert torch.equal(low, expected.values) and torch.equal(first, expected.indices)
        t = torch.randn(units, units, 300, generator=g) * torch.rand(units, units, 300, generator=g).pow(4) * 100
        assert torch.equal(_bits(_sum_over_units(t)), _bits(t.permute(2, 0, 1).contiguous().sum(2).t()))


@pytest.mark.parametrize("map_name, options", [("2s3z", {}), ("3m", {"enemy_ai": "focus", "scripted_allies": True})])
def test_the_compiled_battle_replays_the_eager_one_bit_for_bit(map_name, options):
    import torchrl_marl_attack as tma
    from torchrl_marl_attack.envs.digest import trajectory_digest
    from torchrl_marl_attack.modules import RandomLegalPolicy

    def digest(**more):
        env = tma.make_env(map_name, num_envs=24, seed=0, stream="eval", **options, **more)
        assert env.battle.compiled == bool(more)
        return trajectory_digest(env, RandomLegalPolicy(seed=0), steps=130)  # resets included

    assert digest(compile_battle=True) == digest()
