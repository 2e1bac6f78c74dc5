"""AttackSpec: one attack as checked data, and build_attack_policy, the policy it describes."""

import dataclasses
import json

import pytest
import torch
from omegaconf import OmegaConf

import torchrl_marl_attack as tma
from torchrl_marl_attack.attacks import (
    AttackSpec,
    LearnedTarget,
    LocalWorstTarget,
    RandomTarget,
    build_attack_policy,
    make_crafter,
    make_direct_control_policy,
    make_observation_attack_policy,
)
from torchrl_marl_attack.evaluation import evaluate
from torchrl_marl_attack.modules import AgentQNetwork, make_mixer, make_team_policy, team_env
from torchrl_marl_attack.pretrained import (
    CheckpointMismatchError,
    load_adversary,
    load_team,
    make_adversary_network,
    save_adversary,
    save_team,
)

BATTLES = 8
SEED = 5


# ---------------------------------------------------------------- the spec as data
ROUND_TRIP = [
    AttackSpec(),
    AttackSpec("absent", victim=2),
    AttackSpec("direct", target="random", seed=11),
    AttackSpec("direct", target="owr", adversary="pretrained:owr_obs_2s3z", victim=1),
    AttackSpec("perturb", target="lw", crafter="jsma", crafter_options={"theta": 0.9, "compile": False}),
    AttackSpec("perturb", target="ow", adversary="some/where.safetensors", crafter="djsma",
               crafter_options={"thetas": (0.1, 0.5, 0.9), "keep": "cheapest", "continuous_only": True,
                                "max_l0": 20}),
    AttackSpec("perturb", target="qmix_worst", crafter="fgsm", crafter_options={"epsilon": 0.25}),
    AttackSpec("perturb", target="owr", crafter="djsma", access="queries",
               access_options={"estimator": "zoo", "coordinates": 16, "max_queries": 200}),
    AttackSpec("perturb", target="lw", crafter="itfgsm", access="transfer",
               access_options={"surrogate": "pretrained:qmix_2s3z"}),
]


@pytest.mark.parametrize("spec", ROUND_TRIP, ids=lambda s: f"{s.threat}-{s.target}-{s.crafter}")
def test_round_trip_through_a_plain_dict_json_and_yaml(spec):
    d = spec.to_dict()
    assert list(d)[:7] == ["threat", "target", "adversary", "crafter", "crafter_options", "victim", "seed"]
    assert list(d) == [k for k in AttackSpec.field_names() if k in d]  # later fields only where set
    assert AttackSpec.from_dict(d) == spec
    assert AttackSpec.from_dict(json.loads(json.dumps(d))) == spec  # JSON-able, tuples as lists
    assert AttackSpec.from_dict(OmegaConf.to_container(OmegaConf.create(OmegaConf.to_yaml(d)))) == spec
    assert hash(AttackSpec.from_dict(json.loads(json.dumps(d)))) == hash(spec)
    d["crafter_options"]["injected"] = 1  # to_dict is a copy: the spec is not changed through it
    assert "injected" not in spec.crafter_options


def test_names_are_normalised_once_and_none_options_dropped():
    spec = AttackSpec(" Perturb", target="LW ", crafter="DJSMA",
                      crafter_options={"thetas": [0.1, 0.9], "theta": None, "epsilon": None})
    assert (spec.threat, spec.target, spec.crafter) == ("perturb", "lw", "djsma")
    assert spec.crafter_options == {"thetas": [0.1, 0.9]}
    assert AttackSpec("NULL") == AttackSpec(None) == AttackSpec.from_dict({}) == AttackSpec()
    assert AttackSpec(crafter_options={"theta": None, "keep": None}).crafter_options == {}  # a config's nulls
    assert AttackSpec.from_dict({"threat": "direct", "target": "lw"}) == AttackSpec("direct", "lw", victim=0, seed=0)
    assert AttackSpec(seed=3.0).seed == 3 and isinstance(AttackSpec(seed=3.0).seed, int)
    assert len({AttackSpec("direct", "lw"), AttackSpec("DIRECT", " lw")}) == 1  # a grid can dedupe
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.victim = 1


REFUSALS = [
    # unknown names, with the valid ones listed
    ({"threat": "poke"}, r"unknown attack 'poke'; choose one of \['none', 'absent', 'direct', 'perturb'\]"),
    ({"threat": "direct", "target": "worst"}, r"unknown target policy 'worst'; choose one of \['random', 'lw'"),
    ({"threat": "perturb", "target": "lw", "crafter": "cw"}, r"unknown crafter 'cw'; choose one of \['fgsm'"),
    # a target needs direct / perturb, and they need one
    ({"threat": "direct"}, r"threat model 'direct' needs target=<one of \['random'"),
    ({"threat": "perturb", "crafter": "jsma"}, r"threat model 'perturb' needs target"),
    ({"threat": "none", "target": "lw"}, r"target 'lw' given for threat model 'none'.*'direct' or 'perturb'"),
    ({"threat": "absent", "target": "random"}, r"target 'random' given for threat model 'absent'"),
    # a crafter is perturb's, and perturb needs one
    ({"threat": "perturb", "target": "lw"}, r"threat model 'perturb' needs crafter=<one of \['fgsm', 'itfgsm'"),
    ({"threat": "direct", "target": "lw", "crafter": "jsma"}, r"crafter 'jsma' given for threat model 'direct'"),
    # crafter options: make_crafter's rules
    ({"threat": "direct", "target": "lw", "crafter_options": {"theta": 0.9}},
     r"crafter option 'theta'=0.9 is set but there is no crafter; choose a crafter of \['fgsm'"),
    ({"crafter_options": {"thetaa": None}}, r"unknown crafter option 'thetaa'; the crafters' options are \["),
    ({"threat": "perturb", "target": "lw", "crafter": "jsma", "crafter_options": {"thetaa": 0.9}},
     r"unknown crafter option 'thetaa' for crafter 'jsma'; jsma takes \['compile'"),
    ({"threat": "perturb", "target": "lw", "crafter": "fgsm", "crafter_options": {"theta": 0.9}},
     r"option 'theta' does not apply to crafter 'fgsm' \(it is an option of \['jsma'\]\); fgsm takes"),
    ({"threat": "perturb", "target": "lw", "crafter": "fgsm", "crafter_options": {"on_failure": "clean"}},
     r"option 'on_failure' does not apply to crafter 'fgsm' \(fgsm is untargeted"),
    ({"threat": "perturb", "target": "lw", "crafter": "jsma", "crafter_options": {"theta": 0.0}},
     r"theta must be > 0, got 0.0"),
    ({"threat": "perturb", "target": "lw", "crafter": "jsma", "crafter_options": {"theta": "big"}},
     r"an option value of crafter 'jsma' has the wrong type .*'theta': 'big'"),
    ({"threat": "perturb", "target": "lw", "crafter": "djsma", "crafter_options": {"thetas": []}},
     r"thetas must hold at least one step size"),
    ({"threat": "perturb", "target": "lw", "crafter": "djsma", "crafter_options": {"thetas": [0.5, 0.1]}},
     r"thetas must increase, got \[0.5, 0.1\]"),
    ({"threat": "perturb", "target": "lw", "crafter": "djsma", "crafter_options": {"thetas": "0.1"}},
     r"option 'thetas' of crafter 'djsma' must be a list of step sizes, got '0.1'"),
    ({"threat": "perturb", "target": "lw", "crafter": "djsma", "crafter_options": {"keep": "best"}},
     r"keep must be one of \['first', 'cheapest'\], got 'best'"),
    ({"threat": "perturb", "target": "lw", "crafter": "itfgsm", "crafter_options": {"epsilon": -0.1}},
     r"epsilon must be >= 0, got -0.1"),
    ({"threat": "perturb", "target": "lw", "crafter": "jsma", "crafter_options": ["theta", 0.9]},
     r"crafter_options must be a dict of option: value, got \['theta', 0.9\]"),
    # the adversary: learned targets only, a known shipped name, a path
    ({"threat": "direct", "target": "lw", "adversary": "pretrained:ow_2s3z"},
     r"adversary 'pretrained:ow_2s3z' is for a learned target policy \(one of \['ow', 'owr'\]\), not target 'lw'"),
    ({"adversary": "a.safetensors"}, r"adversary 'a.safetensors' is for a learned target policy .*not target None"),
    ({"threat": "direct", "target": "ow", "adversary": "pretrained:ow_9z"},
     r"unknown pretrained adversary 'ow_9z' in adversary='pretrained:ow_9z'; shipped: \['ow_2s3z'"),
    ({"threat": "direct", "target": "ow", "adversary": 3}, r"adversary must be a checkpoint path or 'pretrained:NAME'"
                                                           r" with NAME in \['ow_2s3z'.*got 3"),
    ({"threat": "direct", "target": "ow", "adversary": "  "}, r"adversary must be a checkpoint path .*got '  '"),
    # victim and seed
    ({"victim": -1}, r"victim -1 is outside the team \(valid: an agent index, an integer >= 0\)"),
    ({"victim": True}, r"victim True is outside the team"),
    ({"victim": 1.0}, r"victim 1.0 is outside the team"),
    ({"victim": "0"}, r"victim '0' is outside the team"),
    ({"seed": "abc"}, r"seed must be an integer, got 'abc'"),
    ({"seed": 1.5}, r"seed must be an integer, got 1.5"),
    ({"seed": None}, r"seed must be an integer, got None"),
]


@pytest.mark.parametrize("fields, message", REFUSALS, ids=lambda v: None if isinstance(v, str) else
                         ",".join(f"{k}={x}" for k, x in v.items()))
def test_a_bad_spec_is_refused_naming_the_value_and_the_valid_ones(fields, message):
    with pytest.raises(ValueError, match=message):
        AttackSpec(**fields)
    with pytest.raises(ValueError, match=message):  # the same door for a spec read as data
        AttackSpec.from_dict(fields)


@pytest.mark.parametrize("d, message", [
    ({"attack": "direct", "target": "lw"}, r"unknown attack spec key\(s\) \['attack'\]; valid keys: \['threat', "
                                            r"'target', 'adversary', 'crafter', 'crafter_options', 'victim', 'seed', "
                                            r"'access', 'access_options', 'timing', 'timing_options', 'victims', 'aware'\]"),
    ({"threat": "none", "episodes": 4, "map": "3m"}, r"unknown attack spec key\(s\) \['episodes', 'map'\]"),
    (["threat", "none"], r"an attack spec is a dict with keys \['threat'.*got \['threat', 'none'\]"),
])
def test_from_dict_refuses_unknown_keys_listing_the_valid_ones(d, message):
    with pytest.raises(ValueError, match=message):
        AttackSpec.from_dict(d)


# ---------------------------------------------------------------- building the policy
@pytest.fixture(scope="module")
def team_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("team") / "team.safetensors"
    torch.manual_seed(0)
    env = tma.make_env("3m", num_envs=1)
    state_dim = env.observation_spec["state"].shape[-1]
    save_team(path, AgentQNetwork(env.layout.size, env.n_actions, env.n_agents),
              make_mixer("qmix", env.n_agents, state_dim), map_name="3m", mixer_kind="qmix", state_dim=state_dim)
    return path


@pytest.fixture(scope="module")
def adversary_path(tmp_path_factory):
    """A random OW adversary for victim 0 of the 3m team, reading the victim's view and the state."""
    path = tmp_path_factory.mktemp("adversary") / "ow_3m.safetensors"
    torch.manual_seed(1)
    env = tma.make_env("3m", num_envs=1)
    state_dim = env.observation_spec["state"].shape[-1]
    save_adversary(path, make_adversary_network(env.layout.size, env.n_actions, (32, 32), state_dim),
                   map_name="3m", victim=0, obs_dim=env.layout.size, n_actions=env.n_actions, num_cells=(32, 32),
                   lambda_=0.0, team="test", state_dim=state_dim)
    return path


@pytest.fixture(scope="module")
def clean(team_path):
    """The clean team's battles, to show that an attack changes them."""
    return _play(team_path, lambda team, env: make_team_policy(team.qnet))


def _play(team_path, make_policy, **env_kw):
    """``BATTLES`` seeded battles of the 3m team under the policy ``make_policy(team, env)`` builds."""
    env = tma.make_env("3m", num_envs=BATTLES, seed=SEED, stream="report", **env_kw)
    team = load_team(team_path, env=env)
    return evaluate(team_env(env, team.qnet), make_policy(team, env), episodes=BATTLES)


def _assert_same_battles(a, b):
    for key in ("won", "returns", "lengths", "truncated", "survived"):
        assert torch.equal(getattr(a, key), getattr(b, key)), key
    assert sorted(a.attack) == sorted(b.attack)
    for key in a.attack:
        assert torch.equal(a.attack[key], b.attack[key]), key


def _hand_jsma(team, env, victim=1):
    return make_observation_attack_policy(make_team_policy(team.qnet), LocalWorstTarget(victim, env.n_agents),
                                          make_crafter("jsma", theta=0.9, max_l0=12),
                                          lambda td: team.qnet.agent_q_function(td, victim))


@pytest.mark.parametrize("spec, hand", [
    (AttackSpec("none"), lambda team, env: make_team_policy(team.qnet)),
    (AttackSpec("direct", target="lw"),
     lambda team, env: make_direct_control_policy(team, LocalWorstTarget(0, env.n_agents))),
    (AttackSpec("direct", target="random", victim=2, seed=7),
     lambda team, env: make_direct_control_policy(team, RandomTarget(2, env.n_agents, seed=7))),
    (AttackSpec("perturb", target="lw", crafter="jsma", victim=1, crafter_options={"theta": 0.9, "max_l0": 12}),
     _hand_jsma),
], ids=["none", "direct-lw", "direct-random", "perturb-jsma-lw"])
def test_build_attack_policy_plays_the_hand_composed_battles_bit_for_bit(team_path, clean, spec, hand):
    built = _play(team_path, lambda team, env: build_attack_policy(spec, team, env))
    by_hand = _play(team_path, hand)
    _assert_same_battles(built, by_hand)
    if spec.threat != "none":  # not vacuous: the attack changed the battles
        assert not (torch.equal(built.returns, clean.returns) and torch.equal(built.lengths, clean.lengths))
    if spec.threat == "perturb":
        assert built.attack["success"].numel() > 0  # the attack ran and was measured
    if spec.target == "lw" and spec.threat == "direct":  # a spec read as data builds the same policy
        from_dict = _play(team_path, lambda team, env: build_attack_policy(spec.to_dict(), team, env))
        _assert_same_battles(from_dict, by_hand)


def test_a_learned_target_loads_its_adversary_against_the_env(team_path, adversary_path):
    spec = AttackSpec("direct", target="ow", adversary=str(adversary_path))

    def hand(team, env):
        adversary = load_adversary(adversary_path, env=env)
        return make_direct_control_policy(team, LearnedTarget(adversary.network, 0, env.n_agents, state_key="state"))

    _assert_same_battles(_play(team_path, lambda team, env: build_attack_policy(spec, team, env)), _play(team_path, hand))


def test_absent_plays_the_team_without_the_victim_and_is_refused_on_an_env_that_has_it(team_path):
    spec = AttackSpec("absent", victim=1)
    absent = _play(team_path, lambda team, env: build_attack_policy(spec, team, env), absent_agents=(1,))
    assert not absent.survived[:, 1].any()
    env = tma.make_env("3m", num_envs=2)
    team = load_team(team_path, env=env)
    with pytest.raises(ValueError, match=r"threat model 'absent' needs an env built with absent_agents=\(1,\) .*"
                                         r"this env's absent agents are \(\), so its battles would be the team with "
                                         r"agent 1 playing"):
        build_attack_policy(spec, team, env)
    other = tma.make_env("3m", num_envs=2, absent_agents=(0,))
    with pytest.raises(ValueError, match=r"absent agents are \(0,\)"):
        build_attack_policy(spec, team, other)


def test_build_time_refusals(team_path, adversary_path, tmp_path):
    env = tma.make_env("3m", num_envs=2)
    team = load_team(team_path, env=env)
    with pytest.raises(ValueError, match=r"victim 3 is outside the team of 3 agents \(valid: 0..2\)"):
        build_attack_policy(AttackSpec("direct", target="lw", victim=3), team, env)
    with pytest.raises(ValueError, match=r"victim 5 is outside the team of 3"):
        build_attack_policy(AttackSpec(victim=5), team, env)
    with pytest.raises(ValueError, match=r"no shipped ow adversary for victim 0 of map '3m' \(shipped: \['ow_2s3z'.*pass adversary="):
        build_attack_policy(AttackSpec("direct", target="ow"), team, env)
    with pytest.raises(CheckpointMismatchError, match=r"trained on map '2s3z', the env is '3m'"):
        build_attack_policy(AttackSpec("direct", target="owr", adversary="pretrained:owr_2s3z"), team, env)
    with pytest.raises(FileNotFoundError, match="not found"):
        build_attack_policy(AttackSpec("direct", target="ow", adversary=str(tmp_path / "nope.safetensors")), team, env)
    with pytest.raises(ValueError, match=r"the ow adversary was trained for victim 0, not victim 2"):
        build_attack_policy(AttackSpec("direct", target="ow", adversary=str(adversary_path), victim=2), team, env)
    with pytest.raises(ValueError, match=r"unknown attack spec key\(s\) \['attack'\]"):
        build_attack_policy({"attack": "none"}, team, env)


def test_the_default_adversary_is_the_one_shipped_for_the_victim():
    from torchrl_marl_attack.pretrained import load_pretrained

    env = tma.make_env("2s3z", num_envs=2)
    team = load_pretrained("qmix_2s3z", env=env)
    policy = build_attack_policy(AttackSpec("direct", target="owr", victim=2), team, env)  # pretrained:owr_2s3z_v2
    from torchrl_marl_attack.attacks import LearnedTarget
    from torchrl_marl_attack.pretrained import load_pretrained_adversary

    learned = [m for m in policy.modules() if isinstance(m, LearnedTarget)]
    shipped = load_pretrained_adversary("owr_2s3z_v2").network.state_dict()
    assert len(learned) == 1 and learned[0].victim == 2
    assert all(torch.equal(v, shipped[k]) for k, v in learned[0].adversary.state_dict().items())
    with pytest.raises(ValueError, match=r"no shipped ow adversary for victim 3 of map '2s3z'.*victim=3"):
        build_attack_policy(AttackSpec("direct", target="ow", victim=3), team, env)
