"""Each training recipe's config: a bad value is refused before any battle or update, nothing written."""

from pathlib import Path

import pytest
from omegaconf import OmegaConf

import torchrl_marl_attack as tma
from torchrl_marl_attack.modules import AgentQNetwork, make_mixer
from torchrl_marl_attack.pretrained import save_team

ROOT = Path(__file__).resolve().parents[1]


def _cfg(name, tmp_path, overrides):
    from torchrl_marl_attack.experiments import compose_config

    cfg = compose_config(ROOT / "recipes" / "config", name, [f"output_dir={tmp_path / 'out'}"])
    for k, v in overrides.items():
        OmegaConf.update(cfg, k, v, force_add=True)
    return cfg


TEAM_CASES = [
    ({"map": "5m"}, ValueError, "unknown combat map .5m.; registered maps"),
    ({"env.name": "vmas:no_such"}, ValueError, "unknown VMAS scenario 'no_such'"),
    ({"env.name": "vmas:navigation"}, ValueError, "needs max_steps"),
    ({"env.name": "gym:CartPole"}, ValueError, "unknown task family 'gym'"),
    ({"enemy_ai": "smart"}, ValueError, "enemy_ai must be one of"),
    ({"env.num_envs": 0}, ValueError, "num_envs must be an integer >= 1, got 0"),
    ({"mixer.kind": "attention"}, ValueError, "unknown mixer 'attention'"),
    ({"init_from": "nope.safetensors"}, FileNotFoundError, "not found"),
    ({"device": "tpu"}, ValueError, "invalid device 'tpu'"),
    ({"env.kwargs": {"enemy_ai": "focus"}}, ValueError, r"env.kwargs sets \['enemy_ai'\]"),
    ({"env.kwargs": {"compile_battle": "yes"}}, ValueError, "compile_battle must be True or False, got 'yes'"),
]


def _case_id(override: dict) -> str:
    key, value = next(iter(override.items()))
    return f"{key}.{next(iter(value))}" if isinstance(value, dict) else key


@pytest.mark.parametrize("override, error, message", TEAM_CASES, ids=[_case_id(o) for o, _, _ in TEAM_CASES])
def test_train_team_refuses_bad_settings(tmp_path, override, error, message):
    from torchrl_marl_attack.training import train_team as train

    with pytest.raises(error, match=message):
        train(_cfg("train_team", tmp_path, {"threads": 1, "env.num_envs": 2, **override}))
    assert not (tmp_path / "out").exists()


def _team(tmp_path):
    env = tma.make_env("3m", num_envs=1)
    s = env.observation_spec["state"].shape[-1]
    save_team(tmp_path / "team.safetensors", AgentQNetwork(env.layout.size, env.n_actions, env.n_agents),
              make_mixer("qmix", env.n_agents, s), map_name="3m", mixer_kind="qmix", state_dim=s)
    return str(tmp_path / "team.safetensors")


ADVERSARY_CASES = [
    ({"victim": 3}, ValueError, r"victim 3 is outside the team of 3 agents \(valid: 0..2\)"),
    ({"lambda_": -0.1}, ValueError, "lambda_ must be >= 0, got -0.1"),
    ({"regulariser": "l2"}, ValueError, "regulariser must be 'softmax' or 'cost', got 'l2'"),
    ({"optim.lr_end": 1.0}, ValueError, r"optim.lr_end=1.0 must lie in \[0, optim.lr="),
    ({"team": "pretrained:qmix_9z"}, KeyError, "unknown pretrained team 'qmix_9z'"),
    ({"enemy_ai": "smart"}, ValueError, "enemy_ai must be one of"),
    ({"defence": {"quarantine": True}}, ValueError, "quarantine=True needs a detector"),
    ({"defence": {"detector": "pretrained:detector_2s3z"}}, ValueError, "trained on map '2s3z', the env is '3m'"),
    ({"timing": {"fraction": 1.5}}, ValueError, r"fraction \(the share of each battle's steps attacked\) must be in \(0, 1\], got 1.5"),
    ({"timing": {"fraction": 0.25, "threshold": 0.3}}, ValueError, r"give \{fraction: f\}"),
    ({"victims": [1, 2]}, ValueError, r"victim 0 is not one of victims \[1, 2\]; set victim=1"),
    ({"victims": [0, 0]}, ValueError, "lists agent 0 twice"),
    ({"victims": [0, 3]}, ValueError, r"victim 3 of victims \[0, 3\] is outside the team \(valid: 0..2\)"),
    ({"victims": [0, 1], "timing": {"fraction": 0.25}}, ValueError, "a joint adversary trains at every step"),
]


@pytest.mark.parametrize("override, error, message", ADVERSARY_CASES, ids=[next(iter(o)) for o, _, _ in ADVERSARY_CASES])
def test_train_adversary_refuses_bad_settings(tmp_path, override, error, message):
    from torchrl_marl_attack.training import train_adversary as train

    settings = {"threads": 1, "env.num_envs": 2, "team": _team(tmp_path), **override}
    with pytest.raises(error, match=message):
        train(_cfg("train_adversary", tmp_path, settings))
    assert not (tmp_path / "out").exists()
