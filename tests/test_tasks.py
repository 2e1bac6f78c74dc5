"""Any team, any env: VMAS built-ins and PettingZoo envs in the team key layout, trained and attacked."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from torchrl.envs import VmasEnv
from torchrl.envs.utils import check_env_specs

from torchrl_marl_attack.attacks import AttackSpec
from torchrl_marl_attack.envs.tasks import make_task_env, observation_bounds
from torchrl_marl_attack.evaluation import evaluate
from torchrl_marl_attack.experiments import Grid, compose_config, evaluate_attack, run_grid
from torchrl_marl_attack.modules import RandomLegalPolicy
from torchrl_marl_attack.pretrained import read_metadata
from torchrl_marl_attack.training import train_team

ROOT = Path(__file__).resolve().parents[1]
NAV = dict(n_agents=2, max_steps=12)


def test_vmas_task_has_the_team_layout_and_the_mean_reward():
    env = make_task_env("vmas:navigation", num_envs=3, seed=0, **NAV)
    td = env.rollout(4, policy=RandomLegalPolicy(seed=1))
    assert td["agents", "action_mask"].all()
    torch.testing.assert_close(td["state"], td["agents", "observation"].flatten(-2))
    # the team reward is the mean of the agents' rewards of the same VMAS env
    raw = VmasEnv("navigation", num_envs=3, continuous_actions=False, categorical_actions=True, seed=0, **NAV)
    actions = td["agents", "action"]
    raw_td = raw.reset()
    rewards = []
    for t in range(4):
        raw_td["agents", "action"] = actions[:, t]
        raw_td = raw.step(raw_td)
        rewards.append(raw_td["next", "agents", "reward"].mean(-2))
        raw_td = raw_td["next"]
    torch.testing.assert_close(td["next", "reward"], torch.stack(rewards, 1))
    check_env_specs(env)
    assert (env.n_agents, env.n_actions, env.layout.size) == (2, 9, env.task.obs_dim)
    assert not env.task.has_win and not env.task.noop_means_dead
    assert observation_bounds(env) == (-float("inf"), float("inf"))  # a crafter never clips what VMAS does not


def test_the_battle_is_a_task_with_a_win_and_the_noop_rule():
    env = make_task_env("2s3z", num_envs=2, seed=0)
    assert env.task.has_win and env.task.noop_means_dead and env.task.obs_dim == 96
    assert observation_bounds(env) == (-1.0, 1.0)


@pytest.mark.parametrize("name, kwargs, match", [
    ("gym:CartPole", {}, "unknown task family 'gym'"),
    ("vmas:no_such_scenario", {}, "unknown VMAS scenario 'no_such_scenario'"),
    ("vmas:navigation", {}, "needs max_steps"),
    ("2s3z", {"max_steps": 5}, "max_steps does not apply to the combat map"),
    ("no_such_map", {}, "unknown combat map 'no_such_map'"),
    ("pettingzoo:no.such.module", {"max_steps": 5}, "cannot be imported"),
    ("pettingzoo:torchrl_marl_attack", {"max_steps": 5}, "has no parallel_env"),
    ("vmas:navigation", {"max_steps": 5, "stream": "nope", "seed": 0}, "unknown seed stream 'nope'"),
])
def test_bad_task_names_are_refused_with_the_valid_ones(name, kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_task_env(name, num_envs=1, **kwargs)


def test_evaluation_of_a_task_without_a_win_reports_returns_only():
    env = make_task_env("vmas:navigation", num_envs=4, seed=0, stream="eval", **NAV)
    result = evaluate(env, RandomLegalPolicy(seed=0))
    summary = result.summary()
    assert result.won is None and result.truncated is None and result.survived is None
    assert "win_rate" not in summary and "survival_rate" not in summary and "timeout_rate" not in summary
    assert summary["episodes"] == 4 and summary["mean_length"] == 12


def test_streams_give_other_episodes_and_a_seed_repeats_them():
    def first_obs(stream, seed):
        return make_task_env("vmas:navigation", num_envs=2, seed=seed, stream=stream, **NAV).reset()["agents", "observation"]

    assert torch.equal(first_obs("report", 0), first_obs("report", 0))
    assert not torch.equal(first_obs("report", 0), first_obs("select", 0))


@pytest.fixture(scope="module")
def nav_team(tmp_path_factory):
    """A VMAS navigation team trained by the library's loop for a few thousand steps (seconds)."""
    out = tmp_path_factory.mktemp("nav_team")
    cfg = compose_config(ROOT / "recipes" / "config", "train_team", [
        "env=vmas_navigation", "env.kwargs.n_agents=2", "env.max_steps=12", "env.num_envs=16", "env.rollout_length=12",
        "total_steps=3072", "eval.interval=1536", "eval.episodes=8", "buffer.warmup_episodes=16", "threads=1",
        "exploration.anneal_steps=1000", f"output_dir={out}"])
    summary = train_team(cfg)
    assert "win_rate" not in summary and summary["mean_length"] == 12
    return str(out / "final.safetensors")


def test_a_task_team_records_its_task_and_is_attacked_on_it(nav_team):
    meta = read_metadata(nav_team)
    assert meta["map"] == "vmas:navigation" and meta["enemy_ai"] is None
    assert meta["task"] == {"name": "vmas:navigation", "max_steps": 12, "kwargs": {"n_agents": 2}}
    clean = evaluate_attack(AttackSpec("none"), nav_team, episodes=6, seed=0)
    lw = evaluate_attack(AttackSpec("direct", target="lw", victim=1), nav_team, episodes=6, seed=0)
    djsma = evaluate_attack(AttackSpec("perturb", target="lw", crafter="djsma", victim=1,
                                       crafter_options={"thetas": [0.1, 0.5, 1.0, 2.0], "max_iter": 20}), nav_team,
                            episodes=6, seed=0)
    assert clean["task"] == {"has_win": False, "noop_means_dead": False} and "win_rate" not in clean
    assert clean["mean_return"] != lw["mean_return"]  # the victim's action changed the episodes
    assert djsma["attacked_steps"] == 6 * 12 and 0 < djsma["mean_l1"]
    assert djsma["target_success_rate"] > 0.5


@pytest.mark.parametrize("spec, kwargs, match", [
    (AttackSpec("absent"), {}, "threat model 'absent' needs the combat battle"),
    (AttackSpec("direct", target="lw"), {"enemy_ai": "focus"}, "apply to the combat battle only"),
    (AttackSpec("direct", target="lw", victim=2), {}, "victim 2"),
    (AttackSpec("direct", target="owr"), {}, "no shipped owr adversary"),
])
def test_what_a_task_team_cannot_do_is_refused_before_any_episode(nav_team, spec, kwargs, match):
    with pytest.raises(ValueError, match=match):
        evaluate_attack(spec, nav_team, episodes=2, **kwargs)


def test_the_grid_runs_and_resumes_a_task_team(nav_team, tmp_path):
    grid = Grid.from_dict({"victims": "all", "sections": {"direct": {"episodes": 4, "axes": {"policy": {
        "none": {"threat": "none"}, "lw": {"threat": "direct", "target": "lw"}}}}}}, n_agents=2)
    first = run_grid(grid, nav_team, tmp_path, progress=False)
    assert first.cells_run > 0 and "win_rate" not in first.get("direct", policy="lw", victim=1)
    again = run_grid(grid, nav_team, tmp_path, progress=False)
    assert again.cells_run == 0 and again.cells_reused == len(grid.cells)  # reused: no win_rate is asked of it
    saved = json.loads((tmp_path / "cells" / "direct" / "policy=lw" / "v1-s0" / "results.json").read_text())
    assert saved["mean_return"] == first.get("direct", policy="lw", victim=1)["mean_return"]


def test_pettingzoo_env_through_the_wrapper(tmp_path):
    pytest.importorskip("mpe2", reason="the PettingZoo MPE envs live in mpe2: pip install -e '.[envs]'")
    env = make_task_env("pettingzoo:mpe2.simple_spread_v4", num_envs=2, seed=0, stream="eval", max_steps=5, N=2)
    check_env_specs(env)
    assert (env.n_agents, env.n_actions) == (2, 5) and not env.task.has_win
    summary = evaluate(env, RandomLegalPolicy(seed=0)).summary()
    assert summary["mean_length"] == 5 and summary["timeout_rate"] == 1.0  # PettingZoo tells its time limit
    # a team of the same sizes loads against it (the checks read the task, never a battle it has not)
    from torchrl_marl_attack.modules import AgentQNetwork, make_mixer
    from torchrl_marl_attack.pretrained import load_team, save_team

    fresh = make_task_env("pettingzoo:mpe2.simple_spread_v4", num_envs=2, max_steps=5, N=2)
    qnet = AgentQNetwork(fresh.task.obs_dim, fresh.n_actions, fresh.n_agents)
    save_team(tmp_path / "team.safetensors", qnet, make_mixer("vdn", 2, fresh.task.state_dim), map_name=fresh.task.name,
              mixer_kind="vdn", state_dim=fresh.task.state_dim, enemy_ai=None)
    assert load_team(tmp_path / "team.safetensors", env=fresh).metadata["map"] == "pettingzoo:mpe2.simple_spread_v4"


def test_the_robustness_grid_and_report_are_checked_before_any_episode(nav_team, tmp_path):
    from omegaconf import OmegaConf

    from torchrl_marl_attack.experiments import check_report

    cfg = compose_config(ROOT / "recipes" / "config", "robustness", [f"team={nav_team}", f"output_dir={tmp_path}"])
    cfg.task = "vmas:navigation"
    grid = Grid.from_dict(OmegaConf.to_container(cfg.grid, resolve=True), n_agents=2)
    check_report(grid, grid.report)  # every table's and claim's cells exist in the grid
    assert {c.key.victim for c in grid.cells if c.key.section == "victims_djsma"} == {0, 1}


def test_the_robustness_recipe_refuses_bad_input_and_writes_nothing(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "out"
    for args, message in ((["team=no/such.safetensors"], "not found"),
                          (["team=pretrained:qmix_2s3z", "victims=[7]"], "victim 7")):
        proc = subprocess.run([sys.executable, str(ROOT / "recipes" / "robustness.py"), *args, f"output_dir={out}"],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode != 0 and message in proc.stderr + proc.stdout, proc.stderr[-2000:]
        assert not out.exists()


def test_a_task_team_is_selected_by_return_on_the_select_stream(nav_team, tmp_path):
    from torchrl_marl_attack.selection import select_checkpoint

    best = str(Path(nav_team).with_name("best.safetensors"))
    selection = select_checkpoint([nav_team, best], "team", output=tmp_path / "chosen.safetensors", episodes=8)
    assert all(s.win_rate is None for s in selection.scores)
    returns = [s.mean_return for s in selection.scores]
    assert returns == sorted(returns, reverse=True) and selection.chosen == selection.scores[0].candidate
    assert read_metadata(tmp_path / "chosen.safetensors")["selection"]["stream"] == "select"


def test_a_task_report_has_returns_and_figures_without_a_win(nav_team, tmp_path):
    from torchrl_marl_attack.experiments import write_report
    from torchrl_marl_attack.selection import select_checkpoint

    team = tmp_path / "team.safetensors"
    select_checkpoint([nav_team], "team", output=team, episodes=4)
    grid = Grid.from_dict({"sections": {
        "direct": {"episodes": 4, "axes": {"policy": {"none": {"threat": "none"}, "lw": {"threat": "direct", "target": "lw"}}}},
        "fgsm": {"episodes": 4, "spec": {"threat": "perturb", "crafter": "fgsm", "target": "lw"},
                 "axes": {"epsilon": {"values": [0.1, 0.5], "set": "crafter_options.epsilon"}}}}}, n_agents=2)
    decl = {"title": "t", "baseline": {"section": "direct", "policy": "none"},
            "tables": [{"title": "Direct", "rows": [{"each": {"section": "direct", "axis": "policy"}, "label": "{policy}"}],
                        "columns": [{"header": "return", "metric": "mean_return", "format": "num_ci"},
                                    {"header": "reduction", "metric": "reduction", "format": "num"}]}],
            "figures": [{"kind": "epsilon_sweep", "file": "eps.png", "series": [{"label": "FGSM", "section": "fgsm"}]}]}
    results = run_grid(grid, str(team), tmp_path / "out", progress=False)
    write_report(results, decl, tmp_path / "out", command="test")
    report = (tmp_path / "out" / "REPORT.md").read_text()
    assert (tmp_path / "out" / "eps.png").stat().st_size > 0
    assert "its team mean return there" in report and "| lw |" in report
