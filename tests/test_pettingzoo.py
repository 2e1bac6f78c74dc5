"""The PettingZoo parallel view of one battle: API compliance and equivalence with Battle/CombatEnv."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pettingzoo.test import parallel_api_test, parallel_seed_test

from torchrl_marl_attack.envs.battle import NO_OP, STOP, Battle
from torchrl_marl_attack.envs.observations import global_state, observe
from torchrl_marl_attack.envs.pettingzoo_env import CombatParallelEnv


def random_legal_actions(env, obs, rng):
    """One legal action per live agent, drawn uniformly under the mask."""
    return {a: int(rng.choice(np.flatnonzero(obs[a]["action_mask"]))) for a in env.agents}


def to_battle_actions(env, actions):
    """The [1, n_agents] battle action tensor: no-op for dead or missing agents."""
    out = torch.full((1, env.battle.n_agents), NO_OP, dtype=torch.long)
    for a, act in actions.items():
        out[0, env.agent_index[a]] = act
    return out


@pytest.mark.parametrize("map_name", ["3m", "2s3z"])
def test_parallel_api(map_name):
    parallel_api_test(CombatParallelEnv(map_name, seed=0), num_cycles=200)


def test_parallel_seed_test_with_unmasked_sampling():
    # parallel_seed_test samples the action space without the mask: the lenient mode serves it
    parallel_seed_test(lambda: CombatParallelEnv("3m", illegal_action="stop"), num_cycles=50)


def test_agents_and_spaces():
    env = CombatParallelEnv("2s3z", seed=0)
    assert env.metadata["name"] == "torchrl_marl_attack_combat_v0"
    assert env.possible_agents == ["stalker_0", "stalker_1", "zealot_2", "zealot_3", "zealot_4"]
    assert env.agents == []
    for a in env.possible_agents:
        space = env.observation_space(a)
        assert space is env.observation_space(a) and env.action_space(a) is env.action_space(a)
        assert space["observation"].shape == (96,) and space["observation"].dtype == np.float32
        assert space["action_mask"].shape == (11,) and space["action_mask"].dtype == np.int8
        assert env.action_space(a).n == 11
    assert env.state_space.shape == (120,) and env.state_space.dtype == np.float32
    assert env.layout.size == 96
    with pytest.raises(ValueError, match="unknown agent"):
        env.action_space("marine_0")
    assert CombatParallelEnv("3m").possible_agents == ["marine_0", "marine_1", "marine_2"]
    small = CombatParallelEnv("3m", last_action_obs=False, agent_id_obs=False)
    obs, _ = small.reset(seed=0)
    assert obs["marine_0"]["observation"].shape == small.observation_space("marine_0")["observation"].shape
    with pytest.raises(ValueError, match="render_mode"):
        CombatParallelEnv("3m", render_mode="human")
    with pytest.raises(ValueError, match="illegal_action"):
        CombatParallelEnv("3m", illegal_action="ignore")


def test_full_random_episode_removes_all_agents():
    env = CombatParallelEnv("2s3z", seed=1)
    rng = np.random.default_rng(0)
    obs, infos = env.reset(seed=1)
    assert set(obs) == set(infos) == set(env.possible_agents)
    finished: set[str] = set()
    steps = 0
    while env.agents:
        live = list(env.agents)
        obs, rewards, terms, truncs, infos = env.step(random_legal_actions(env, obs, rng))
        steps += 1
        for d in (obs, rewards, terms, truncs, infos):
            assert set(d) == set(live)
        assert len(set(rewards.values())) == 1  # one team reward
        for a in live:
            assert obs[a]["observation"].dtype == np.float32
            assert env.observation_space(a).contains(obs[a])
            np.testing.assert_array_equal(infos[a]["action_mask"], obs[a]["action_mask"])
            assert infos[a]["action_mask"].dtype == np.int8
            assert isinstance(infos[a]["battle_won"], bool)
            assert isinstance(terms[a], bool) and isinstance(truncs[a], bool)
            assert not (terms[a] and truncs[a])
            if terms[a] or truncs[a]:
                finished.add(a)
        assert not finished & set(env.agents), "a finished agent came back"
        alive = env.battle.alive[0, : env.battle.n_agents].tolist()
        if env.agents:  # mid-battle: live agents are exactly the live allies
            assert env.agents == [a for a in env.possible_agents if alive[env.agent_index[a]]]
        state = env.state()
        assert state.dtype == np.float32 and env.state_space.contains(state)
    assert finished == set(env.possible_agents)
    assert steps <= env.map.episode_limit
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_matches_battle_step_for_step():
    """Observations, rewards, flags and state equal a Battle stepped with the same actions."""
    for map_name, seed in (("3m", 3), ("2s3z", 4)):
        env = CombatParallelEnv(map_name, illegal_action="stop")  # lets a live agent be left out
        ref = Battle(map_name, batch_size=1, seed=seed)
        ref.seed(seed)
        ref.reset()
        rng = np.random.default_rng(seed)
        obs, _ = env.reset(seed=seed)
        while True:
            ref_obs = observe(ref)[0].numpy()
            ref_mask = ref.action_mask()[0].numpy()
            for a in obs:
                i = env.agent_index[a]
                np.testing.assert_array_equal(obs[a]["observation"], ref_obs[i])
                np.testing.assert_array_equal(obs[a]["action_mask"], ref_mask[i].astype(np.int8))
            np.testing.assert_array_equal(env.state(), global_state(ref)[0].numpy())
            if not env.agents:
                break
            actions = random_legal_actions(env, obs, rng)
            left_out = next(iter(actions)) if len(actions) > 1 else None
            if left_out is not None:
                actions.pop(left_out)  # in "stop" mode a live agent left out is fed stop
            out = ref.step(to_battle_actions(env, actions if left_out is None else {**actions, left_out: STOP}))
            obs, rewards, terms, truncs, infos = env.step(actions)
            for a in rewards:
                assert rewards[a] == float(out["reward"][0])
                assert infos[a]["battle_won"] == bool(out["won"][0])
                assert infos[a].get("missing_action", False) == (a == left_out)
                assert "illegal_action" not in infos[a]
            done = bool(out["terminated"][0] | out["truncated"][0])
            assert (env.agents == []) == done


def test_matches_combat_env():
    from torchrl_marl_attack.envs.torchrl_env import CombatEnv

    seed = 7
    cenv = CombatEnv("3m", num_envs=1, seed=seed)
    td = cenv.reset()
    env = CombatParallelEnv("3m")
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(0)
    total = 0.0
    while env.agents:
        o = np.stack([obs[a]["observation"] for a in env.possible_agents if a in obs])
        idx = [env.agent_index[a] for a in env.possible_agents if a in obs]
        np.testing.assert_array_equal(o, td["agents", "observation"][0, idx].numpy())
        actions = random_legal_actions(env, obs, rng)
        td["agents", "action"] = to_battle_actions(env, actions)
        td = cenv.step(td)["next"]
        obs, rewards, terms, truncs, _ = env.step(actions)
        r = float(td["reward"][0, 0])
        assert all(v == r for v in rewards.values())
        total += r
        assert (env.agents == []) == bool(td["done"][0, 0])
    assert 0.0 <= total <= 20.0 + 1e-4


def test_reset_seeding():
    env = CombatParallelEnv("2s3z", seed=0)
    env.reset(seed=11)
    a = env.state()
    env.reset(seed=11)
    b = env.state()
    env.reset()  # no seed: the generator goes on, a different start
    c = env.state()
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    fresh = CombatParallelEnv("2s3z", seed=11)  # the constructor seed serves the first reset
    fresh.reset()
    np.testing.assert_array_equal(fresh.state(), a)


def test_strict_mode_rejects_illegal_actions():
    env = CombatParallelEnv("3m", seed=0)
    obs, _ = env.reset(seed=0)
    # the sides start out of shooting range, and no-op is only legal for dead units
    mask = obs["marine_1"]["action_mask"]
    assert mask[STOP] and not mask[NO_OP] and not mask[6:].any()
    allowed = ", ".join(f"{k} ({env.action_name(k)})" for k in np.flatnonzero(mask))
    with pytest.raises(ValueError) as err:
        env.step({"marine_0": STOP, "marine_1": 6, "marine_2": STOP})
    msg = str(err.value)
    assert "marine_1" in msg and "action 6 (attack enemy 0)" in msg and f"[{allowed}]" in msg
    with pytest.raises(ValueError, match="'marine_0'.*not available"):
        env.step({"marine_0": NO_OP})
    with pytest.raises(ValueError, match="unknown agent 'zealot_0'"):
        env.step({"zealot_0": STOP})
    with pytest.raises(ValueError, match="out of range"):
        env.step({"marine_0": 9})
    with pytest.raises(TypeError, match="integer"):
        env.step({"marine_0": 1.0})
    # nothing was stepped by the rejected calls
    assert int(env.battle.steps[0]) == 0
    env.step({"marine_0": np.int64(STOP), "marine_1": np.array(STOP), "marine_2": torch.tensor(STOP)})
    assert int(env.battle.steps[0]) == 1


def test_stop_mode_replaces_illegal_actions_with_stop():
    env = CombatParallelEnv("3m", illegal_action="stop")
    ref = CombatParallelEnv("3m")
    env.reset(seed=2)
    ref.reset(seed=2)
    obs, rewards, _, _, infos = env.step({"marine_0": 6, "marine_1": NO_OP, "marine_2": STOP})
    ref_obs, ref_rewards, _, _, ref_infos = ref.step({a: STOP for a in ref.agents})
    assert infos["marine_0"]["illegal_action"] == 6 and infos["marine_1"]["illegal_action"] == NO_OP
    assert "illegal_action" not in infos["marine_2"]
    assert rewards == ref_rewards
    for a in obs:
        np.testing.assert_array_equal(obs[a]["observation"], ref_obs[a]["observation"])


def test_episode_limit_truncates_every_agent():
    from torchrl_marl_attack.envs.maps import MapSpec

    short = MapSpec("2m_short", allies=("marine",) * 2, enemies=("marine",) * 2, episode_limit=3)
    env = CombatParallelEnv(short, seed=0)
    env.reset(seed=0)
    for _ in range(2):
        _, _, terms, truncs, _ = env.step({a: STOP for a in env.agents})
        assert not any(terms.values()) and not any(truncs.values())
    _, _, terms, truncs, infos = env.step({a: STOP for a in env.agents})
    assert truncs == {"marine_0": True, "marine_1": True}
    assert terms == {"marine_0": False, "marine_1": False}
    assert env.agents == [] and not infos["marine_0"]["battle_won"]
