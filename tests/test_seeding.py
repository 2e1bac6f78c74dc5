"""Seed streams never share a battle; checkpoint selection is a command on its own stream."""

import pytest
import torch

import torchrl_marl_attack as tma
from torchrl_marl_attack.modules import AgentQNetwork, make_mixer
from torchrl_marl_attack.pretrained import read_metadata, save_team
from torchrl_marl_attack.seeding import STREAMS, seed_record, stream_seed
from torchrl_marl_attack.selection import select_checkpoint


def _starts(env, resets: int) -> torch.Tensor:
    """Start positions of ``resets`` full resets of ``env``'s battles, [resets * num_envs, units * 2]."""
    rows = []
    for _ in range(resets):
        env.reset()
        rows.append(env.battle.pos.reshape(env.num_envs, -1).clone())
    return torch.cat(rows)


def _shared(a: torch.Tensor, b: torch.Tensor) -> int:
    """How many rows of ``a`` also occur in ``b`` (bit-identical start positions)."""
    common = set(map(tuple, a.tolist())) & set(map(tuple, b.tolist()))
    return len(common)


def test_streams_are_distinct_and_deterministic():
    seeds = {stream_seed(s, k) for s in STREAMS for k in range(200)}
    assert len(seeds) == len(STREAMS) * 200
    assert stream_seed("report", 3) == stream_seed("report", 3)
    assert seed_record("select", 2) == {"stream": "select", "seed": 2, "battle_seed": stream_seed("select", 2)}


def test_a_training_env_and_a_reporting_env_with_the_same_seed_never_share_a_start():
    train = tma.make_env("2s3z", num_envs=128, seed=0, stream="train")
    report = tma.make_env("2s3z", num_envs=128, seed=0, stream="report")
    train_starts, report_starts = _starts(train, 20), _starts(report, 20)
    assert _shared(train_starts, report_starts) == 0
    # the recipes reseed the training env with seed + step on resume: still another stream
    for step in (1, 2, 5):
        train.set_seed(0 + step)
        assert _shared(_starts(train, 2), report_starts) == 0
    # and the in-run evaluation and selection streams are apart from both
    for stream in ("eval", "select"):
        other = _starts(tma.make_env("2s3z", num_envs=128, seed=0, stream=stream), 5)
        assert _shared(other, report_starts) == 0 and _shared(other, train_starts) == 0


def test_without_streams_the_same_seed_replays_the_same_battles():
    """The check above can fail: two envs of one stream (or none) and one seed share every start."""
    a = _starts(tma.make_env("2s3z", num_envs=32, seed=0), 2)
    b = _starts(tma.make_env("2s3z", num_envs=32, seed=0), 2)
    assert _shared(a, b) == 64
    c = _starts(tma.make_env("2s3z", num_envs=32, seed=0, stream="report"), 2)
    d = _starts(tma.make_env("2s3z", num_envs=32, seed=0, stream="report"), 2)
    assert torch.equal(c, d)


@pytest.mark.parametrize("kwargs, error, message", [
    ({"stream": "test"}, ValueError, "unknown seed stream 'test'"),
    ({"stream": "Report"}, ValueError, "valid streams"),
    ({"stream": "report", "seed": 1.5}, ValueError, "seed must be an integer, got 1.5"),
], ids=["unknown", "case", "float-seed"])
def test_make_env_refuses_a_bad_stream(kwargs, error, message):
    with pytest.raises(error, match=message):
        tma.make_env("3m", num_envs=2, **kwargs)


def _team(path, seed):
    torch.manual_seed(seed)
    env = tma.make_env("3m", num_envs=1)
    state_dim = env.observation_spec["state"].shape[-1]
    save_team(path, AgentQNetwork(env.layout.size, env.n_actions, env.n_agents),
              make_mixer("qmix", env.n_agents, state_dim), map_name="3m", mixer_kind="qmix", state_dim=state_dim)


def test_select_checkpoint_ranks_candidates_on_the_select_stream_and_records_it(tmp_path):
    from torchrl_marl_attack.evaluation import evaluate
    from torchrl_marl_attack.modules import make_team_policy, team_env
    from torchrl_marl_attack.pretrained import load_team

    paths = [str(tmp_path / f"team{i}.safetensors") for i in range(3)]
    for i, p in enumerate(paths):
        _team(p, seed=i)
    out = tmp_path / "chosen.safetensors"
    sel = select_checkpoint(paths, "team", episodes=24, seed=4, output=out)
    # every candidate scored on the same battles of the select stream: recompute each score independently
    for score in sel.scores:
        env = tma.make_env("3m", num_envs=24, seed=4, stream="select")
        team = load_team(score.path, env=env)
        result = evaluate(team_env(env, team.qnet), make_team_policy(team.qnet), episodes=24)
        assert score.win_rate == pytest.approx(result.won.float().mean().item())
        assert score.mean_return == pytest.approx(result.returns.float().mean().item(), abs=1e-5)
    keys = [(-s.win_rate, -s.mean_return) for s in sel.scores]
    assert keys == sorted(keys) and sel.chosen == sel.scores[0].candidate
    meta = read_metadata(out)["selection"]
    assert meta["stream"] == "select" and meta["seed"] == 4 and meta["battle_seed"] == stream_seed("select", 4)
    assert [c["candidate"] for c in meta["candidates"]] == [s.candidate for s in sel.scores]
    assert meta["chosen"] == sel.chosen
    # the chosen file holds the chosen candidate's weights
    from safetensors.torch import load_file
    chosen = load_file(str(out))
    original = load_file(next(s.path for s in sel.scores if s.candidate == sel.chosen))
    assert chosen.keys() == original.keys() and all(torch.equal(chosen[k], original[k]) for k in chosen)


@pytest.mark.parametrize("candidates, kind, message", [
    ([], "team", "non-empty list"),
    ("a.safetensors", "team", "non-empty list"),
    (["x"], "model", "unknown kind 'model'"),
    (["nope.safetensors"], "team", "not found"),
], ids=["empty", "string", "kind", "missing"])
def test_select_checkpoint_refuses_bad_input_before_any_battle(tmp_path, candidates, kind, message):
    out = tmp_path / "chosen.safetensors"
    with pytest.raises((ValueError, FileNotFoundError), match=message):
        select_checkpoint(candidates, kind, episodes=4, output=out)
    assert not out.exists()


def test_select_checkpoint_refuses_candidates_of_two_maps(tmp_path):
    _team(tmp_path / "a.safetensors", 0)
    env = tma.make_env("8m", num_envs=1)
    s = env.observation_spec["state"].shape[-1]
    save_team(tmp_path / "b.safetensors", AgentQNetwork(env.layout.size, env.n_actions, env.n_agents),
              make_mixer("qmix", env.n_agents, s), map_name="8m", mixer_kind="qmix", state_dim=s)
    with pytest.raises(ValueError, match=r"different maps \['3m', '8m'\]"):
        select_checkpoint([str(tmp_path / "a.safetensors"), str(tmp_path / "b.safetensors")], "team", episodes=4)
