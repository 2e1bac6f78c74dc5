"""Bad input at every entry point: refused with the bad value named, before anything happens.

Entry points: ``make_env``, ``CombatEnv.step``, ``Battle.step``, the VMAS scenario in
its two action forms (through ``vmas.make_env`` and ``torchrl.envs.VmasEnv``) and the
PettingZoo view. Each case checks the exception type, that the message names the bad
value, and that the battles did not move. Then the positive side: the discrete VMAS
forms play the same battles as ``make_env`` given the same seed and actions.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import vmas
from torchrl.envs import VmasEnv

import torchrl_marl_attack as tma
from torchrl_marl_attack.envs.battle import NO_OP, STOP, Battle
from torchrl_marl_attack.envs.pettingzoo_env import CombatParallelEnv
from torchrl_marl_attack.envs.scenario import CombatScenario

B = 2  # battles per env in the bad-input cases
ATTACK_0 = 6  # attack enemy 0: out of shooting range at the start of every battle
STOP_AND_MOVES = r"\[1 \(stop\), 2 \(move north\), 3 \(move south\), 4 \(move east\), 5 \(move west\)\]"


def _snapshot(battle: Battle) -> dict[str, torch.Tensor]:
    return {k: getattr(battle, k).clone() for k in ("pos", "health", "shield", "steps", "last_action")}


def _assert_untouched(battle: Battle, before: dict[str, torch.Tensor]) -> None:
    for k, v in before.items():
        assert torch.equal(getattr(battle, k), v), f"battle.{k} changed by a refused step"


def _stops(n_envs: int, n_agents: int) -> torch.Tensor:
    return torch.full((n_envs, n_agents), STOP, dtype=torch.long)


# ----------------------------------------------------------------------------- make_env
@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(map_name="4x4"), KeyError, r"unknown map '4x4'.*registered maps"),
        (dict(num_envs=0), ValueError, r"num_envs must be an integer >= 1, got 0"),
        (dict(num_envs=-1), ValueError, r"num_envs must be an integer >= 1, got -1"),
        (dict(num_envs=1.5), ValueError, r"num_envs must be an integer >= 1, got 1\.5"),
        (dict(num_envs=True), ValueError, r"num_envs must be an integer >= 1, got True"),
        (dict(device="tpu"), ValueError, r"device 'tpu'.*use 'cpu' or 'cuda"),
        (dict(device="cuda:99"), ValueError, r"'cuda:99'"),
        (dict(enemy_ai="smart"), ValueError, r"enemy_ai must be one of .*got 'smart'"),
        (dict(absent_agents=(5,)), ValueError, r"absent_agents \[5\] are outside the team of 5 agents"),
        (dict(absent_agents=(-1,)), ValueError, r"absent_agents \[-1\] are outside the team"),
        (dict(compile_battle="yes"), ValueError, r"compile_battle must be True or False, got 'yes'"),
    ],
    ids=["bad-map", "num_envs-0", "num_envs-negative", "num_envs-float", "num_envs-bool", "device-tpu",
         "device-cuda99", "enemy_ai", "absent-agent-5", "absent-agent-negative", "compile_battle"],
)
def test_make_env_refuses(kwargs, error, match):
    with pytest.raises(error, match=match):
        tma.make_env(**kwargs)


# ----------------------------------------------------------------------------- CombatEnv.step
def _combat_bad_actions(A: int, n: int) -> list:
    float_ = _stops(B, A).float()
    bool_ = torch.ones(B, A, dtype=torch.bool)
    extra_dim = _stops(B, A)[..., None]
    one_hot = torch.nn.functional.one_hot(_stops(B, A), n)
    out_of_range = _stops(B, A)
    out_of_range[1, 3] = n
    negative = _stops(B, A)
    negative[0, 2] = -1
    no_op = _stops(B, A)
    no_op[1, 4] = NO_OP
    attack = _stops(B, A)
    attack[0, 1] = ATTACK_0
    return [
        pytest.param(float_, TypeError, r"integer action indices .*got dtype torch\.float32", id="float"),
        pytest.param(bool_, TypeError, r"got dtype torch\.bool", id="bool"),
        pytest.param(extra_dim, ValueError, rf"shape \({B}, {A}\) .*got \({B}, {A}, 1\)", id="shape-extra-dim"),
        pytest.param(one_hot, ValueError, rf"got \({B}, {A}, {n}\)", id="shape-one-hot"),
        pytest.param(out_of_range, ValueError, rf"action {n} of agent 3 in battle 1 is out of range; "
                     rf"valid actions are 0\.\.{n - 1}", id="out-of-range"),
        pytest.param(negative, ValueError, r"action -1 of agent 2 in battle 0 is out of range", id="negative"),
        pytest.param(no_op, ValueError, rf"action 0 \(no-op\) of agent 4 in battle 1 is not available "
                     rf"\(action mask allows {STOP_AND_MOVES}\)", id="illegal-no-op"),
        pytest.param(attack, ValueError, r"action 6 \(attack enemy 0\) of agent 1 in battle 0 is not available",
                     id="illegal-attack"),
    ]


@pytest.mark.parametrize("action, error, match", _combat_bad_actions(5, 11))
def test_combat_env_step_refuses(action, error, match):
    env = tma.make_env("2s3z", num_envs=B, seed=0)
    td = env.reset()
    before = _snapshot(env.battle)
    td["agents", "action"] = action
    with pytest.raises(error, match=match):
        env.step(td)
    _assert_untouched(env.battle, before)
    assert int(env.vmas_env.steps.sum()) == 0


def test_combat_env_validate_actions_false_is_an_opt_out():
    env = tma.make_env("2s3z", num_envs=B, seed=0, validate_actions=False)
    td = env.reset()
    td["agents", "action"] = torch.full((B, 5), NO_OP)  # illegal for live units: not checked
    env.step(td)
    assert (env.battle.steps == 1).all()


# ----------------------------------------------------------------------------- Battle.step
@pytest.mark.parametrize(
    "action, error, match",
    _combat_bad_actions(5, 11) + [
        pytest.param([[STOP] * 5] * B, TypeError, r"actions must be a tensor .*got list", id="list"),
        pytest.param(torch.full((B, 5), 99), ValueError, r"action 99 of agent 0 in battle 0 is out of range",
                     id="action-99"),
    ],
)
def test_battle_step_refuses(action, error, match):
    battle = Battle("2s3z", batch_size=B, seed=0)
    battle.reset()
    before = _snapshot(battle)
    with pytest.raises(error, match=match):
        battle.step(action)
    with pytest.raises(error, match=match):
        battle.check_actions(action)
    _assert_untouched(battle, before)


def test_battle_refuses_a_compile_flag_that_is_not_a_bool():
    with pytest.raises(ValueError, match=r"compile must be True or False, got 1"):
        Battle("3m", batch_size=2, compile=1)


def test_battle_step_validate_false_is_an_opt_out():
    battle = Battle("2s3z", batch_size=B, seed=0)
    battle.reset()
    battle.step(torch.full((B, 5), NO_OP), validate=False)  # illegal for live units: not checked
    assert (battle.steps == 1).all()


def test_battle_with_scripted_allies_checks_only_the_form():
    from torchrl_marl_attack.envs.battle import BattleConfig

    battle = Battle("3m", batch_size=B, seed=0, config=BattleConfig(scripted_allies=True))
    battle.reset()
    battle.step(torch.zeros(B, 3, dtype=torch.long))  # ignored actions: the mask does not apply
    with pytest.raises(ValueError, match="action 9 of agent 0"):
        battle.step(torch.full((B, 3), 9))


# ----------------------------------------------------------------------------- the VMAS scenario
def _vmas(form: str, map_name: str = "2s3z", num_envs: int = B):
    """(VMAS Environment, stepper) for one way of driving the scenario."""
    if form in ("continuous", "discrete"):
        env = vmas.make_env(CombatScenario(), num_envs=num_envs, continuous_actions=form == "continuous",
                            map_name=map_name, seed=0)
        env.reset()

        def step(actions):  # [B, A] action values
            cols = actions.unbind(1)
            return env.step([c[:, None].float() if form == "continuous" else c[:, None] for c in cols])

        return env, step
    continuous = form == "VmasEnv-continuous"
    tenv = VmasEnv(CombatScenario(), num_envs=num_envs, categorical_actions=True, continuous_actions=continuous,
                   map_name=map_name, seed=0)
    td = tenv.reset()

    def step(actions):
        td["agents", "action"] = actions[..., None].float() if continuous else actions
        return tenv.step(td)

    return tenv._env, step


def _as_under_python_O(env, actions: torch.Tensor) -> None:
    """Feeds the scenario what VMAS hands it when ``python -O`` strips VMAS's own asserts.

    ``actions`` [B, A] float. VMAS asserts on NaN and on out-of-range actions before the
    scenario sees them; without its asserts the value reaches the scenario as ``u``: the
    index itself in the continuous form, ``2 u_range p / (n - 1) - u_range`` in the
    discrete form, where ``p`` is the index with 0 moved to the middle for odd ``n``
    (VMAS's ``Environment._set_action``).
    """
    sc = env.scenario
    n = sc.battle.n_actions
    u_range = float(n - 1)
    for i, agent in enumerate(env.agents):
        a = actions[:, i : i + 1]
        if not env.continuous_actions:
            p = a.clone()
            if n % 2:
                p[a == 0] = n // 2
                p[(a > 0) & (a <= n // 2)] -= 1
            a = p / (n - 1) * (2 * u_range) - u_range
        agent.action.u = a
    for agent in env.world.agents:
        sc.env_process_action(agent)
    sc.post_step()


def _vmas_cases():
    A, n = 5, 11
    cases = []
    for form in ("continuous", "discrete", "VmasEnv-continuous", "VmasEnv-discrete"):
        no_op = _stops(B, A)
        no_op[1, 3] = NO_OP
        attack = _stops(B, A)
        attack[0, 2] = ATTACK_0
        cases += [
            pytest.param(form, "step", no_op, ValueError,
                         rf"action 0 \(no-op\) of agent 3 in battle 1 is not available \(action mask allows "
                         rf"{STOP_AND_MOVES}\)", id=f"{form}-illegal-no-op"),
            pytest.param(form, "step", attack, ValueError,
                         r"action 6 \(attack enemy 0\) of agent 2 in battle 0 is not available", id=f"{form}-illegal-attack"),
        ]
        if form.endswith("continuous"):  # values VMAS lets through to the scenario
            smac = torch.tensor([[6.0, 2.4, 7.6, 1.0, 1.0], [1.0] * 5])  # the brief's [6, 2.4, 7.6]
            negative = _stops(B, A).float()
            negative[1, 0] = -1.0
            half = _stops(B, A).float()
            half[0, 4] = 1.5
            cases += [
                pytest.param(form, "step", smac, ValueError,
                             rf"action 2\.4 of agent 1 \(ally_1_stalker\) in battle 0 is not an integer action index; "
                             rf"valid: 0\.\.{n - 1}", id=f"{form}-non-integer"),
                pytest.param(form, "step", half, ValueError, r"action 1\.5 of agent 4 \(ally_4_zealot\) in battle 0 "
                             r"is not an integer", id=f"{form}-half"),
                pytest.param(form, "step", negative, ValueError,
                             r"action -1 of agent 0 \(ally_0_stalker\) in battle 1 is out of range; valid: 0\.\.10",
                             id=f"{form}-negative"),
            ]
        if not form.startswith("VmasEnv"):  # what VMAS's asserts catch first, as under python -O
            nan = _stops(B, A).float()
            nan[0, 1] = math.nan
            high = _stops(B, A).float()
            high[1, 2] = n
            low = _stops(B, A).float()
            low[1, 4] = -1.0
            cases += [
                pytest.param(form, "-O", nan, ValueError,
                             r"action nan of agent 1 \(ally_1_stalker\) in battle 0 is not a number", id=f"{form}-O-nan"),
                pytest.param(form, "-O", high, ValueError,
                             r"action 11 of agent 2 \(ally_2_zealot\) in battle 1 is out of range", id=f"{form}-O-out-of-range"),
                pytest.param(form, "-O", low, ValueError,
                             r"action -1 of agent 4 \(ally_4_zealot\) in battle 1 is out of range", id=f"{form}-O-negative"),
            ]
    return cases


@pytest.mark.parametrize("form, how, actions, error, match", _vmas_cases())
def test_vmas_scenario_refuses(form, how, actions, error, match):
    env, step = _vmas(form)
    battle = env.scenario.battle
    before = _snapshot(battle)
    with pytest.raises(error, match=match):
        step(actions) if how == "step" else _as_under_python_O(env, actions)
    _assert_untouched(battle, before)
    assert int(env.steps.sum()) == 0


def test_vmas_discrete_form_uses_vmas_discrete_action_api():
    env, _ = _vmas("discrete")
    assert all(str(env.get_agent_action_space(a)) == "Discrete(11)" for a in env.agents)
    assert all(a.discrete_action_nvec == [11] for a in env.world.agents)
    tenv = VmasEnv(CombatScenario(), num_envs=B, continuous_actions=False, categorical_actions=True, map_name="2s3z")
    spec = tenv.full_action_spec["agents", "action"]
    assert spec.space.n == 11 and spec.dtype == torch.long and spec.shape == (B, 5)
    mask = tenv.reset()["agents", "info", "action_mask"]
    assert mask.dtype == torch.float32 and mask.shape == (B, 5, 11)
    assert torch.equal(mask.bool(), tenv._env.scenario.mask)


# ----------------------------------------------------------------------------- PettingZoo
@pytest.mark.parametrize(
    "actions, error, match",
    [
        pytest.param({"marine_0": STOP, "marine_1": STOP, "marine_2": STOP, "zealot_0": STOP}, ValueError,
                     r"unknown agent 'zealot_0'; agents of map '3m' are \['marine_0', 'marine_1', 'marine_2'\]",
                     id="unknown-agent"),
        pytest.param({"marine_0": STOP, "marine_1": 9, "marine_2": STOP}, ValueError,
                     r"action 9 of agent 'marine_1' is out of range; valid actions are 0\.\.8", id="out-of-range"),
        pytest.param({"marine_0": -1, "marine_1": STOP, "marine_2": STOP}, ValueError,
                     r"action -1 of agent 'marine_0' is out of range", id="negative"),
        pytest.param({"marine_0": STOP, "marine_1": STOP, "marine_2": ATTACK_0}, ValueError,
                     r"action 6 \(attack enemy 0\) of agent 'marine_2' is not available", id="illegal"),
        pytest.param({"marine_0": NO_OP, "marine_1": STOP, "marine_2": STOP}, ValueError,
                     r"action 0 \(no-op\) of agent 'marine_0' is not available", id="illegal-no-op"),
        pytest.param({"marine_0": STOP, "marine_2": STOP}, ValueError,
                     r"no action for live agent\(s\) \['marine_1'\]", id="missing-live-agent"),
        pytest.param({}, ValueError, r"no action for live agent\(s\) \['marine_0', 'marine_1', 'marine_2'\]",
                     id="empty-dict"),
        pytest.param({"marine_0": 1.0, "marine_1": STOP, "marine_2": STOP}, TypeError,
                     r"action of agent 'marine_0' must be an integer action index, got 1\.0", id="float"),
        pytest.param({"marine_0": True, "marine_1": STOP, "marine_2": STOP}, TypeError,
                     r"must be an integer action index, got True", id="bool"),
        pytest.param([STOP, STOP, STOP], TypeError, r"actions must be a dict .*got list", id="non-dict"),
    ],
)
def test_pettingzoo_step_refuses(actions, error, match):
    env = CombatParallelEnv("3m", seed=0)
    env.reset(seed=0)
    before = _snapshot(env.battle)
    with pytest.raises(error, match=match):
        env.step(actions)
    _assert_untouched(env.battle, before)


def test_pettingzoo_stop_mode_feeds_stop_to_a_missing_live_agent():
    env = CombatParallelEnv("3m", illegal_action="stop")
    ref = CombatParallelEnv("3m")
    env.reset(seed=5)
    ref.reset(seed=5)
    obs, rewards, _, _, infos = env.step({"marine_0": STOP, "marine_2": 2})
    ref_obs, ref_rewards, _, _, _ = ref.step({"marine_0": STOP, "marine_1": STOP, "marine_2": 2})
    assert infos["marine_1"]["missing_action"] is True
    assert "missing_action" not in infos["marine_0"] and "illegal_action" not in infos["marine_1"]
    assert rewards == ref_rewards
    for a in obs:
        np.testing.assert_array_equal(obs[a]["observation"], ref_obs[a]["observation"])
    with pytest.raises(ValueError, match="unknown agent 'hydra_0'"):  # still refused in "stop" mode
        env.step({"hydra_0": STOP})


# ----------------------------------------------------------------------------- same battles
def test_vmas_forms_play_the_same_battles_as_make_env():
    """Random legal actions read from the mask; every form drives the same Battle."""
    n_envs, steps, seed = 4, 30, 11
    ref = tma.make_env("2s3z", num_envs=n_envs)
    forms = {form: _vmas(form, num_envs=n_envs) for form in ("discrete", "VmasEnv-discrete")}
    for battle in [ref.battle] + [env.scenario.battle for env, _ in forms.values()]:
        battle.seed(seed)
    td = ref.reset()
    tenv_td = None
    for env, _ in forms.values():
        env.reset()
    tenv = forms["VmasEnv-discrete"]
    gen = torch.Generator().manual_seed(0)
    rewards = 0.0
    for t in range(steps):
        mask = td["agents", "action_mask"]
        for form, (env, _) in forms.items():
            sc = env.scenario
            assert torch.equal(sc.obs, td["agents", "observation"]), (form, t)
            infos = env.get_from_scenario(get_observations=False, get_rewards=False, get_infos=True, get_dones=False)[0]
            assert torch.equal(torch.stack([i["action_mask"] for i in infos], 1).bool(), mask), (form, t)
        if tenv_td is not None:
            assert torch.equal(tenv_td["agents", "observation"], td["agents", "observation"]), t
            assert torch.equal(tenv_td["agents", "info", "action_mask"].bool(), mask), t
        actions = torch.multinomial(mask.flatten(0, 1).float(), 1, generator=gen).view(n_envs, 5)
        td["agents", "action"] = actions
        td = ref.step(td)["next"]
        rewards += float(td["reward"].sum())
        for form, (env, step) in forms.items():
            out = step(actions)
            if form == "VmasEnv-discrete":
                tenv_td = out["next"]
                assert torch.equal(tenv_td["agents", "reward"][:, 0], td["reward"]), t
            else:
                assert torch.equal(out[1][0], td["reward"][:, 0]), (form, t)
    assert rewards > 0  # the battles were fought
    assert not tenv[0].scenario.battle.alive.all()  # units died: shots were exchanged
