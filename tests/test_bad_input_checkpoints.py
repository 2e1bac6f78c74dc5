"""Bad input at the checkpoint and attack-building doors: refused with a clear message, nothing built.

Checkpoint metadata is JSON a stranger can edit; it is checked (types, ranges, and the
tensor shapes it implies against the file's header) before any network is allocated.
"""

import json
import time

import pytest
import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

import torchrl_marl_attack as tma
from torchrl_marl_attack.attacks import make_target_policy
from torchrl_marl_attack.modules import AgentQNetwork, make_mixer
from torchrl_marl_attack.pretrained import (
    CheckpointMismatchError,
    load_adversary,
    load_pretrained,
    load_team,
    make_adversary_network,
    resolve_adversary_path,
    resolve_team_path,
    save_adversary,
    save_team,
)


def _team_file(path):
    env = tma.make_env("3m", num_envs=1)
    s = env.observation_spec["state"].shape[-1]
    save_team(path, AgentQNetwork(env.layout.size, env.n_actions, env.n_agents), make_mixer("qmix", env.n_agents, s),
              map_name="3m", mixer_kind="qmix", state_dim=s)
    return env


def _adversary_file(path):
    env = tma.make_env("3m", num_envs=1)
    save_adversary(path, make_adversary_network(env.layout.size, env.n_actions, [16]), map_name="3m", victim=0,
                   obs_dim=env.layout.size, n_actions=env.n_actions, num_cells=[16], lambda_=0.0, team="t")
    return env


def _tamper(path, key, edit):
    """Rewrites the JSON metadata under ``key`` of ``path`` with ``edit(meta)``, weights unchanged."""
    with safe_open(str(path), framework="pt") as f:
        metadata = dict(f.metadata())
    meta = json.loads(metadata[key])
    edit(meta)
    metadata[key] = json.dumps(meta)
    save_file(load_file(str(path)), str(path), metadata=metadata)


def _set(*keys_value):
    *keys, value = keys_value

    def edit(meta):
        d = meta
        for k in keys[:-1]:
            d = d[k]
        if value is _DELETE:
            del d[keys[-1]]
        else:
            d[keys[-1]] = value
    return edit


_DELETE = object()

TEAM_CASES = [
    (("qnet", "hidden_size", 1_000_000_000), r"qnet.hidden_size=1000000000 must be an integer in \[1, 65536\]"),
    (("qnet", "hidden_size", 32), r"qnet.fc1.weight is \[64, 42\], metadata implies \[32, 42\]"),
    (("qnet", "hidden_size", "64"), r"qnet.hidden_size='64' must be an integer"),
    (("qnet", "hidden_size", True), r"qnet.hidden_size=True must be an integer"),
    (("qnet", "recurrent", "false"), r"qnet.recurrent='false' must be true or false"),
    (("qnet", "recurrent", False), r"unexpected \['qnet.rnn.bias_hh_l0'"),
    (("qnet", "obs_dim", -3), r"qnet.obs_dim=-3 must be an integer"),
    (("qnet", "n_agents", _DELETE), r"lacks 'qnet.n_agents'"),
    (("mixer", "kind", "attention"), r"mixer.kind='attention' must be 'qmix' or 'vdn'"),
    (("mixer", "embed_dim", 10**7), r"mixer.embed_dim=10000000 must be an integer"),
    (("map", 3), r"map=3 must be a map name"),
]


@pytest.mark.parametrize("edit, message", TEAM_CASES, ids=[f"{'.'.join(map(str, e[:-1]))}={e[-1]!r}"[:40]
                                                          for e, _ in TEAM_CASES])
def test_load_team_refuses_tampered_metadata_before_building(tmp_path, edit, message):
    path = tmp_path / "team.safetensors"
    _team_file(path)
    _tamper(path, "team", _set(*edit))
    start = time.perf_counter()
    with pytest.raises(CheckpointMismatchError, match=message):
        load_team(path)
    assert time.perf_counter() - start < 5  # generous: the point is that nothing of 10^9 is allocated


ADVERSARY_CASES = [
    (("victim", -1), r"victim=-1 must be an integer in \[0, 65536\]"),
    (("victim", "0"), r"victim='0' must be an integer"),
    (("num_cells", [10**9]), r"num_cells=\[1000000000\] must be a list of 1 to 16 layer sizes"),
    (("num_cells", []), r"num_cells=\[\] must be a list"),
    (("num_cells", [32]), r"0.weight is \[16, 42\], metadata implies \[32, 42\]"),
    (("obs_dim", 2.5), r"obs_dim=2.5 must be an integer"),
    (("state_dim", -1), r"state_dim=-1 must be an integer in \[0"),
    (("victims", [0, 0]), r"victims=\[0, 0\] must list two or more distinct agent indices"),
    (("victims", [1, 0]), r"victims=\[1, 0\] must list .* the first victim=0"),
    (("victims", [0, 1]), r"weights do not match the network its metadata describes"),  # a one-victim network's weights, a joint adversary's metadata
]


@pytest.mark.parametrize("edit, message", ADVERSARY_CASES, ids=[f"{e[0]}={e[-1]!r}"[:40] for e, _ in ADVERSARY_CASES])
def test_load_adversary_refuses_tampered_metadata_before_building(tmp_path, edit, message):
    path = tmp_path / "adv.safetensors"
    _adversary_file(path)
    _tamper(path, "adversary", _set(*edit))
    with pytest.raises(CheckpointMismatchError, match=message):
        load_adversary(path)


def test_untampered_checkpoints_still_load(tmp_path):
    _team_file(tmp_path / "team.safetensors")
    _adversary_file(tmp_path / "adv.safetensors")
    assert load_team(tmp_path / "team.safetensors").qnet.hidden_size == 64
    assert load_adversary(tmp_path / "adv.safetensors").victim == 0
    assert load_pretrained("qmix_2s3z").qnet.recurrent is True


@pytest.mark.parametrize("call, error, message", [
    (lambda p: load_team(p / "missing.safetensors"), FileNotFoundError, "no checkpoint at"),
    (lambda p: load_team(p / "adv.safetensors"), ValueError, "not a torchrl_marl_attack team checkpoint"),
    (lambda p: load_adversary(p / "team.safetensors"), ValueError, "not a torchrl_marl_attack adversary"),
    (lambda p: load_team(p / "team.safetensors", env=tma.make_env("8m", num_envs=1)), CheckpointMismatchError,
     "trained on map '3m', the env is '8m'"),
    (lambda p: load_adversary(p / "adv.safetensors", env=tma.make_env("2s3z", num_envs=1)), CheckpointMismatchError,
     "trained on map '3m'"),
    (lambda p: resolve_team_path("pretrained:qmix_9z"), KeyError, r"unknown pretrained team 'qmix_9z'; shipped: \['qmix_2s3z', 'qmix_2s3z_atla', 'qmix_2s3z_robust', 'qmix_2s3z_seed3', 'qmix_2s3z_seed4', 'qmix_2s3z_seed5', 'qmix_2s3z_seed6', 'qmix_2s3z_seed7', 'qmix_2s3z_surrogate'\]"),
    (lambda p: resolve_adversary_path("pretrained:owr_3m"), KeyError, "unknown pretrained adversary 'owr_3m'"),
    (lambda p: resolve_team_path("nope.safetensors"), FileNotFoundError, "pretrained:NAME"),
], ids=["missing", "adversary-as-team", "team-as-adversary", "other-map", "adversary-other-map", "unknown-team",
        "unknown-adversary", "missing-path"])
def test_checkpoint_doors(tmp_path, call, error, message):
    _team_file(tmp_path / "team.safetensors")
    _adversary_file(tmp_path / "adv.safetensors")
    with pytest.raises(error, match=message):
        call(tmp_path)


@pytest.mark.parametrize("name, victim, kwargs, message", [
    ("worst", 0, {}, r"unknown target policy 'worst'; choose one of \['random', 'lw', 'qmix_worst', 'qmix_worst_joint', 'ow', 'owr'\]"),
    ("lw", 3, {}, "victim 3 is outside the team of 3"),
    ("lw", -1, {}, "victim must be an agent index >= 0, got -1"),
    ("ow", 0, {}, "needs a trained adversary checkpoint"),
    ("owr", 1, {"adversary": "adv"}, "trained for victim 0, not victim 1"),
], ids=["unknown", "victim-high", "victim-negative", "no-adversary", "adversary-victim"])
def test_make_target_policy_doors(tmp_path, name, victim, kwargs, message):
    env = _team_file(tmp_path / "team.safetensors")
    team = load_team(tmp_path / "team.safetensors", env=env)
    if kwargs.get("adversary"):
        _adversary_file(tmp_path / "adv.safetensors")
        kwargs = {"adversary": load_adversary(tmp_path / "adv.safetensors", env=env)}
    with pytest.raises(ValueError, match=message):
        make_target_policy(name, team, victim, env.n_agents, **kwargs)


def test_a_metadata_shape_lie_is_caught_even_where_sizes_are_in_range(tmp_path):
    """The strict load would catch it too, but only after building the network the metadata describes."""
    path = tmp_path / "team.safetensors"
    _team_file(path)
    _tamper(path, "team", _set("qnet", "n_actions", 12))
    with pytest.raises(CheckpointMismatchError, match=r"qnet.fc2.weight is \[9, 64\], metadata implies \[12, 64\]"):
        load_team(path)
    assert torch.get_default_device().type == "cpu"  # the meta-device context did not leak
