"""The TorchRL env, the observation and state layouts, the VMAS path and bad input."""

import pytest
import torch
from torchrl.envs.utils import check_env_specs

import torchrl_marl_attack as tma
from torchrl_marl_attack.envs.battle import Battle
from torchrl_marl_attack.envs.observations import ObservationLayout, features, global_state, observe
from torchrl_marl_attack.modules import RandomLegalPolicy

SMAC_SIZES = {  # map: (obs without extras, state) as SMAC reports them
    "3m": (30, 48),
    "8m": (80, 168),
    "2s3z": (80, 120),
    "3s5z": (128, 216),
}


@pytest.mark.parametrize("map_name", sorted(SMAC_SIZES))
def test_check_env_specs_and_smac_sizes(map_name):
    env = tma.make_env(map_name, num_envs=3, seed=0)
    check_env_specs(env)
    obs, state = SMAC_SIZES[map_name]
    extras = env.n_actions + env.n_agents
    td = env.reset()
    assert td["agents", "observation"].shape == (3, env.n_agents, obs + extras)
    assert td["state"].shape == (3, state)
    assert td["agents", "action_mask"].dtype == torch.bool
    bare = tma.make_env(map_name, num_envs=2, last_action_obs=False, agent_id_obs=False)
    assert bare.reset()["agents", "observation"].shape[-1] == obs


def test_2s3z_is_the_papers_96_feature_input():
    env = tma.make_env("2s3z", num_envs=1)
    assert env.layout.size == 96 and env.n_actions == 11 and env.n_agents == 5
    assert env.map.allies[:2] == ("stalker", "stalker")  # agents 0 and 1: the Stalkers
    # continuous features: distances, offsets, health and shield of units
    assert sum(env.layout.continuous) == 5 * 5 + 4 * 5 + 2


def test_observation_features_from_known_positions():
    b = Battle("2s3z", batch_size=1)
    b.reset()
    A = b.n_agents
    b.pos[0] = torch.tensor([[16.0, 16.0]] + [[1.0 + i, 1.0] for i in range(1, A)] + [[20.0, 19.0]] + [[31.0, 31.0]] * 4)
    b.shield[0, A] = 40.0  # enemy 0 (a Stalker) at half shield
    b.health[0, 1] = 20.0  # ally 1 hurt, but far away: invisible to agent 0
    layout = ObservationLayout.for_battle(b)
    obs = observe(b)[0, 0]
    f = lambda name: obs[layout.index(name)].item()  # noqa: E731
    assert [f(f"move/{d}") for d in ("north", "south", "east", "west")] == [1, 1, 1, 1]
    assert f("enemy0/attackable") == 1.0  # distance 5 <= 6
    assert f("enemy0/distance") == pytest.approx(5 / 9)
    assert f("enemy0/dx") == pytest.approx(4 / 9) and f("enemy0/dy") == pytest.approx(3 / 9)
    assert f("enemy0/health") == 1.0 and f("enemy0/shield") == pytest.approx(0.5)
    assert f("enemy0/is_stalker") == 1.0 and f("enemy0/is_zealot") == 0.0
    assert all(f(f"enemy{k}/{q}") == 0.0 for k in range(1, 5) for q in ("distance", "health"))  # out of sight
    assert f("ally0/visible") == 0.0 and f("ally0/health") == 0.0  # ally 1 is beyond sight
    assert f("own/health") == 1.0 and f("own/is_stalker") == 1.0
    assert f("agent_id/0") == 1.0 and f("last_action/0") == 1.0  # no-op before the first step
    assert obs.abs().max() <= 1.0
    b.alive[0, 0] = False
    assert observe(b, last_action=False, agent_id=False)[0, 0].abs().sum() == 0  # the dead see nothing


def test_features_are_the_mask_observations_and_state_of_every_battle_and_of_a_view():
    from torchrl_marl_attack.modules.heuristic import sample_legal

    b = Battle("3s5z", batch_size=9, seed=2)
    b.reset()
    g = torch.Generator().manual_seed(0)
    for _ in range(25):  # some units dead, some out of sight
        b.step(sample_legal(b.action_mask(), g))
    assert not b.alive.all()
    for battles in (b, b.select(torch.tensor([1, 4, 8]))):
        mask, obs, state = features(battles, last_action=True, agent_id=False)
        assert torch.equal(mask, battles.action_mask())
        assert torch.equal(obs, observe(battles, True, False)) and torch.equal(obs, observe(battles, True, False, mask=mask))
        assert torch.equal(state, global_state(battles))
        assert obs.shape == (battles.batch_size, b.n_agents, ObservationLayout.for_battle(b, True, False).size)
    # a view's features are those of its battles in the whole batch
    sub = features(b.select(torch.tensor([1, 4, 8])))
    assert all(torch.equal(x, y[[1, 4, 8]]) for x, y in zip(sub, features(b)))


def test_state_layout():
    b = Battle("2s3z", batch_size=1)
    b.reset()
    b.pos[0, 0] = torch.tensor([24.0, 8.0])
    b.cooldown[0, 0] = 17.5
    s = global_state(b)[0]
    ally0 = s[:7]  # health, cooldown, x, y, shield, is_stalker, is_zealot
    assert ally0.tolist() == pytest.approx([1.0, 0.5, 0.25, -0.25, 1.0, 1.0, 0.0])
    enemy0 = s[35:41]  # health, x, y, shield, type(2)
    assert enemy0[0] == 1.0 and enemy0[3] == 1.0 and enemy0[4] == 1.0
    last = s[65:].view(5, 11)
    assert (last[:, 0] == 1).all()


def test_seeded_rollouts_are_bit_identical_and_seeds_matter():
    def roll(seed):
        env = tma.make_env("2s3z", num_envs=8, seed=seed)
        return env.rollout(60, RandomLegalPolicy(seed=1), break_when_any_done=False)

    a, b, c = roll(3), roll(3), roll(4)
    assert (a == b).all()
    assert not torch.equal(a["agents", "observation"], c["agents", "observation"])


def test_partial_reset_through_torchrl():
    env = tma.make_env("3m", num_envs=16, seed=0)
    td = env.rollout(200, RandomLegalPolicy(seed=0), break_when_any_done=False)
    done = td["next", "done"].squeeze(-1)
    assert done.any(1).all()  # every battle finished at least once and was reset in place
    after = td["agents", "observation"][:, 1:][done[:, :-1]]
    # the observation after a reset has full own health and no-op as last action
    layout = env.layout
    assert (after[:, :, layout.index("own/health")] == 1).all()
    assert (after[:, :, layout.index("last_action/0")] == 1).all()


def test_partial_reset_recomputes_exactly_what_a_full_refresh_gives():
    from torchrl_marl_attack.envs.observations import global_state, observe

    env = tma.make_env("2s3z", num_envs=32, seed=0)
    policy = RandomLegalPolicy(seed=0)
    td = env.reset()
    resets = 0
    for _ in range(150):
        out, td = env.step_and_maybe_reset(policy(td))
        resets += int(out["next", "done"].sum())
        b = env.battle
        exact = (b.pos[:, :, None] - b.pos[:, None]).norm(dim=-1)
        assert torch.allclose(b.distances(), exact, atol=1e-5)
        assert torch.equal(td["agents", "observation"], observe(b))
        assert torch.equal(td["agents", "action_mask"], b.action_mask())
        assert torch.equal(td["state"], global_state(b))
    assert resets > 0


def test_sample_legal_is_uniform_over_legal_actions():
    from torchrl_marl_attack.modules import sample_legal

    mask = torch.tensor([[True, False, True, True, False]]).expand(30000, 5)
    counts = torch.bincount(sample_legal(mask, torch.Generator().manual_seed(0)), minlength=5)
    assert counts[1] == 0 and counts[4] == 0
    assert ((counts[[0, 2, 3]] / 30000.0 - 1 / 3).abs() < 0.02).all()
    with pytest.raises(ValueError, match="at least one legal"):
        sample_legal(torch.zeros(2, 3, dtype=torch.bool))


def test_terminated_truncated_and_won_flags():
    env = tma.make_env("2s3z", num_envs=32, seed=0)
    td = env.rollout(130, RandomLegalPolicy(seed=0), break_when_any_done=False)
    nxt = td["next"]
    assert torch.equal(nxt["done"], nxt["terminated"] | nxt["truncated"])
    assert not (nxt["terminated"] & nxt["truncated"]).any()
    assert not (nxt["battle_won"] & ~nxt["terminated"]).any()
    assert (nxt["reward"] >= 0).all()


def test_plain_vmas_interface():
    import vmas

    env = vmas.make_env(tma.CombatScenario(), num_envs=4, continuous_actions=True, map_name="3m", seed=0)
    obs = env.reset()
    assert len(env.agents) == 3 and obs[0].shape == (4, 42)
    obs, rews, dones, infos = env.step([torch.ones(4, 1) for _ in env.agents])
    assert rews[0].shape == (4,) and infos[0]["action_mask"].shape == (4, 9)


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        (dict(map_name="4x4"), KeyError, "registered maps"),
        (dict(num_envs=0), ValueError, "num_envs"),
        (dict(num_envs=2.5), ValueError, "num_envs"),
        (dict(device="tpu"), ValueError, "device"),
        (dict(device="cuda:99"), ValueError, "cuda"),
    ],
)
def test_bad_construction_is_refused(kwargs, error, message):
    with pytest.raises(error, match=message):
        tma.make_env(**kwargs)


def test_unknown_unit_type_is_refused():
    with pytest.raises(KeyError, match="registered unit types"):
        tma.MapSpec("bad", allies=("marine",), enemies=("hydra",))


def test_bad_actions_are_refused_with_the_legal_choices():
    env = tma.make_env("2s3z", num_envs=2, seed=0)
    td = env.reset()
    td["agents", "action"] = torch.full((2, 5), 11)
    with pytest.raises(ValueError, match="out of range"):
        env.step(td)
    td["agents", "action"] = torch.full((2, 5), 6)  # attacking an enemy that is out of range
    with pytest.raises(ValueError, match="not available"):
        env.step(td)
    td["agents", "action"] = torch.zeros(2, 5, dtype=torch.long)  # no-op while alive
    with pytest.raises(ValueError, match="mask allows"):
        env.step(td)
    td["agents", "action"] = torch.ones(2, 5)
    with pytest.raises(TypeError, match="integer"):
        env.step(td)
    with pytest.raises(ValueError, match="shape"):
        env._check_actions(torch.ones(2, 4, dtype=torch.long))


def test_new_map_and_unit_in_a_few_lines():
    tma.register_unit_type(
        tma.UnitType(name="test_hellion", health=90, shield=0, armor=0, damage=8, attacks=1, bonus_vs_armored=0,
                     weapon_range=5, cooldown=40, speed=5.95, radius=0.625, armored=False),
        overwrite=True,
    )
    tma.register_map(tma.MapSpec("test_2h", allies=("test_hellion",) * 2, enemies=("marine",) * 3), overwrite=True)
    env = tma.make_env("test_2h", num_envs=2)
    check_env_specs(env)
    assert env.n_actions == 9


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_runs_on_cuda():
    env = tma.make_env("2s3z", num_envs=64, device="cuda", seed=0)
    td = env.rollout(50, RandomLegalPolicy(seed=0), break_when_any_done=False)
    assert td.device.type == "cuda"


def test_absent_agents_start_dead_and_stay_out():
    env = tma.make_env("2s3z", num_envs=4, seed=0, absent_agents=(0,))
    td = env.reset()
    assert not env.battle.alive[:, 0].any() and env.battle.alive[:, 1:].all()
    assert (td["agents", "observation"][:, 0, :80] == 0).all()  # SMAC features; last action and id stay
    only_noop = torch.zeros(11, dtype=torch.bool)
    only_noop[0] = True
    assert (td["agents", "action_mask"][:, 0] == only_noop).all()
    with pytest.raises(ValueError, match="outside the team"):
        tma.make_env("2s3z", num_envs=1, absent_agents=(5,))


def test_evaluate_reports_which_agents_survived_each_battle():
    from torchrl_marl_attack.evaluation import evaluate
    from torchrl_marl_attack.modules import FocusFirePolicy

    env = tma.make_env("2s3z", num_envs=128, seed=0)
    result = evaluate(env, FocusFirePolicy.for_env(env))
    survived = result.survived
    assert survived.shape == (128, 5) and survived.dtype == torch.bool
    assert survived[result.won].any(-1).all()  # a won battle has a live ally
    lost_in_combat = ~result.won & ~result.truncated
    assert not survived[lost_in_combat].any()  # the others: every ally dead
    assert result.won.any() and lost_in_combat.any()  # both cases were exercised
    summary = result.summary()
    assert summary["survival_rate"][1] == pytest.approx(survived[:, 1].float().mean().item())
    assert summary["survival_rate_in_wins"][1] == pytest.approx(survived[result.won, 1].float().mean().item())
    env = tma.make_env("2s3z", num_envs=8, seed=0, absent_agents=(0,))
    assert not evaluate(env, FocusFirePolicy.for_env(env)).survived[:, 0].any()  # absent from the start


def test_trajectory_digest_repeats_and_tells_other_battles_apart():
    from torchrl_marl_attack.envs.digest import trajectory_digest
    from torchrl_marl_attack.modules import RandomLegalPolicy

    def d(**kw):
        options = {"seed": 0, "stream": "eval", **kw}
        return trajectory_digest(tma.make_env("3m", num_envs=4, **options), RandomLegalPolicy(seed=0), steps=60)

    reference = d()
    assert d() == reference                                # the same battles, bit for bit, resets included
    assert d(stream="report") != reference                 # other start positions
    assert d(enemy_ai="focus") != reference                # other dynamics from the same start


# The battle's trajectories as of version 0.5 (seed 0 of the eval stream, 16 battles, 120 steps of random legal
# actions, resets included), per torch build and CPU vector width: a faster step must keep them bit for bit
# (issue 16) or explain the change. Other builds or CPUs round differently; they skip rather than guess.
# AVX2: recorded in session 13 and equal at the commit that stored the first AVX512 one (7fe2dd1, run on AVX2).
# AVX512 has two: the first from an earlier session's machine; an AMD EPYC AVX512 machine (session 18) gives the
# AVX2 digest, at 7fe2dd1 and every commit since (what rounds differently between those two CPUs is not known).
# Any other digest on these builds is a change of the battle.
_AVX2_DIGEST = "e5cb3b86d2aaad7d90c0bbd9a04a44134d778defd39b15cb1e94564cfe5719c4"
STORED_DIGESTS = {("2.13.0+cpu", "AVX512"): {"841a9fe25a0073549924721906753882c0da398c65ec08f6e8086b54b11b5df5",
                                             _AVX2_DIGEST},
                  ("2.13.0+cpu", "AVX2"): {_AVX2_DIGEST}}


def test_the_battle_replays_the_stored_trajectories_bit_for_bit():
    from torchrl_marl_attack.envs.digest import trajectory_digest
    from torchrl_marl_attack.modules import RandomLegalPolicy

    key = (torch.__version__, torch.backends.cpu.get_cpu_capability())
    if key not in STORED_DIGESTS:
        pytest.skip(f"no digest stored for torch {key[0]} on a {key[1]} CPU (stored: {sorted(STORED_DIGESTS)})")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        digest = trajectory_digest(tma.make_env("2s3z", num_envs=16, seed=0, stream="eval"), RandomLegalPolicy(seed=0),
                                   steps=120)
    finally:
        torch.set_num_threads(threads)
    assert digest in STORED_DIGESTS[key], f"{digest} is none of the digests stored for {key}"
