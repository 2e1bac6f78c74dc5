"""A team axis: one grid for several teams, statistics across them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiny_checkpoints import tiny_checkpoints
from torchrl_marl_attack.experiments import Grid, across_teams, run_team_grid
from torchrl_marl_attack.experiments.teams import bootstrap_ci, iqm

GRID = {"sections": {"direct": {"episodes": 4, "axes": {"policy": {"none": {"threat": "none"},
                                                                  "lw": {"threat": "direct", "target": "lw"}}}}}}


def test_iqm_and_the_bootstrap_interval_by_hand():
    x = np.array([0.9, 0.1, 0.5, 0.7, 0.3, 0.2, 0.8, 0.4])  # sorted: .1 .2 .3 .4 .5 .7 .8 .9; middle half .3 .4 .5 .7
    assert iqm(x) == pytest.approx((0.3 + 0.4 + 0.5 + 0.7) / 4)
    lo, hi = bootstrap_ci(x, np.mean, reps=4000, seed=1)
    se = x.std(ddof=0) / math.sqrt(len(x))
    assert lo < x.mean() < hi and hi - lo == pytest.approx(2 * 1.96 * se, rel=0.15)  # the normal interval's width
    assert bootstrap_ci(x, np.mean, reps=4000, seed=1) == [lo, hi]  # seeded: the same interval


def test_a_grid_runs_for_every_team_and_is_summarised_across_them(tmp_path, tiny_teams):
    teams = tiny_teams(3)
    grid = Grid.from_dict(GRID, n_agents=3)
    results = run_team_grid(grid, teams, tmp_path / "out", labels=["a", "b", "c"], progress=False)
    assert list(results.teams) == ["a", "b", "c"]
    assert (tmp_path / "out" / "teams" / "b" / "cells" / "direct" / "policy=lw" / "v0-s0" / "results.json").exists()
    rows = across_teams(results, "mean_return")
    clean = next(r for r in rows if r["path"] == "direct/policy=none/v0-s0")
    values = list(clean["teams"].values())
    assert clean["n_teams"] == 3 and clean["median"] == pytest.approx(float(np.median(values)))
    assert clean["median_ci95"][0] <= clean["median"] <= clean["median_ci95"][1]
    again = run_team_grid(grid, teams, tmp_path / "out", labels=["a", "b", "c"], progress=False)
    assert all(r.cells_run == 0 for r in again.teams.values())  # resumed per cell


def test_bad_team_lists_are_refused_before_any_battle(tmp_path):
    team, _ = tiny_checkpoints(tmp_path)
    other = tmp_path / "8m"
    other.mkdir()
    team_8m, _ = tiny_checkpoints(other, map_name="8m")
    grid = Grid.from_dict(GRID, n_agents=3)
    out = tmp_path / "out"
    with pytest.raises(ValueError, match="at least one team"):
        run_team_grid(grid, [], out)
    with pytest.raises(ValueError, match=r"listed twice"):
        run_team_grid(grid, [str(team), str(team)], out, labels=["x", "y"])
    with pytest.raises(ValueError, match=r"different maps or tasks \['3m', '8m'\]"):
        run_team_grid(grid, [str(team), str(team_8m)], out)
    assert not out.exists()


def test_every_cell_writes_the_per_battle_records_its_summary_is_computed_from(tmp_path):
    import json

    from torchrl_marl_attack.evaluation.evaluate import EvaluationResult
    from torchrl_marl_attack.experiments import run_grid
    from torchrl_marl_attack.experiments.run import check_battle_records, read_battle_records

    team, _ = tiny_checkpoints(tmp_path)
    grid = Grid.from_dict({"sections": {"djsma": {"episodes": 5, "spec": {"threat": "perturb", "crafter": "djsma",
                                                                           "crafter_options": {"thetas": [0.3, 0.9],
                                                                                               "max_iter": 4},
                                                                           "target": "lw"}}}}, n_agents=3)
    run_grid(grid, str(team), tmp_path / "out", progress=False)
    folder = tmp_path / "out" / "cells" / "djsma" / "v0-s0"
    records = read_battle_records(folder / "battles.npz")
    summary = json.loads((folder / "results.json").read_text())
    assert records["return"].shape == (5,) and records["won"].dtype == bool
    assert int(records["attacked_steps"].sum()) == summary["attacked_steps"] == len(records["step/l1"])
    again = json.loads(json.dumps(EvaluationResult.from_battle_records(records).summary()))
    assert {k: summary[k] for k in again} == again  # every summary number, exactly, from the records
    check_battle_records(records, summary)
    records["return"][0] += 1.0  # a records file that does not match its summary
    with pytest.raises(ValueError, match=r"do not give its summary \(mean_return, mean_return_ci95 differ\)"):
        check_battle_records(records, summary)


def test_the_marl_eval_export_has_its_documented_schema(tmp_path, tiny_teams):
    import json

    from torchrl_marl_attack.experiments.teams import marl_eval_json

    teams = tiny_teams(2)
    grid = Grid.from_dict(GRID, n_agents=3)
    results = run_team_grid(grid, teams, tmp_path / "out", labels=["a", "b"], progress=False)
    data = json.loads(json.dumps(marl_eval_json(results, tmp_path / "out", algorithm="qmix")))
    # marl-eval's README: env -> task -> algorithm -> run -> {step_k: {step_count, metric: [episodes]}, absolute_metrics}
    (env, tasks), = data.items()
    assert env == "3m" and set(tasks) == {"direct/policy=none/v0-s0", "direct/policy=lw/v0-s0"}
    runs = tasks["direct/policy=lw/v0-s0"]["qmix"]
    assert set(runs) == {"a", "b"}
    for run in runs.values():
        assert isinstance(run["step_1"]["step_count"], int)
        assert len(run["absolute_metrics"]["return"]) == 4 and set(run["absolute_metrics"]["win_rate"]) <= {0.0, 1.0}
        assert sum(run["absolute_metrics"]["win_rate"]) / 4 == results.teams["a" if run is runs["a"] else "b"].get(
            "direct", policy="lw")["win_rate"]


def test_the_leaderboard_takes_the_worst_cell_of_each_threat_model():
    from torchrl_marl_attack.experiments.leaderboard import leaderboard, render_leaderboard

    def cell(path, attack, win, **extra):
        return {"path": path, "summary": {"attack": attack, "win_rate": win, "win_rate_ci95": [win - 0.01, win + 0.01],
                                          "mean_return": 0.0, **extra}}

    runs = {"strong": {"cells": [cell("clean", "none", 0.9), cell("d/lw", "direct", 0.3), cell("d/owr", "direct", 0.1),
                                 cell("p/cap30", "perturb", 0.5, crafter_options={"max_l1": 30.0}),
                                 cell("p/cap30b", "perturb", 0.4, crafter_options={"max_l1": 30}),
                                 cell("q", "perturb", 0.6, access="queries")]},
            "weak": {"cells": [cell("clean", "none", 0.95), cell("d/lw", "direct", 0.05)]}}
    rows = leaderboard(runs)
    assert [r["team"] for r in rows] == ["strong", "weak"]  # most robust (highest worst case) first
    strong = rows[0]
    assert strong["worst"]["direct"]["cell"] == "d/owr" and strong["worst"]["white-box, L1 <= 30"]["score"] == 0.4
    assert strong["worst"]["query-only"]["score"] == 0.6 and "white-box, L1 <= 16" not in strong["worst"]
    page = render_leaderboard(rows, "cmd", {"strong": "a.json", "weak": "b.json"})
    assert "| strong<br>one adversary | 90.0%" in page and "`d/owr`" in page
    # one team against adversaries of several training seeds: the row is the worst over all of them
    seeds = leaderboard({"t": [runs["strong"], {"cells": [cell("clean", "none", 0.5), cell("d/owr", "direct", 0.02)]}]})
    assert seeds[0]["runs"] == 2 and seeds[0]["clean"]["score"] == 0.9  # the first run's clean team
    assert seeds[0]["worst"]["direct"] == {"score": 0.02, "ci95": [0.01, 0.03], "cell": "run 2: d/owr"}
    assert "worst of 2 adversaries" in render_leaderboard(seeds, "cmd", {"t": "a.json`<br>`b.json"})
    with pytest.raises(ValueError, match="no clean cell"):
        leaderboard({"x": {"cells": [cell("d", "direct", 0.1)]}})


def test_tma_leaderboard_writes_the_page_and_its_json(tmp_path):
    import json

    from torchrl_marl_attack.cli import main

    run = {"cells": [{"path": "clean", "summary": {"attack": "none", "win_rate": 0.9, "win_rate_ci95": [0.8, 0.95],
                                                   "mean_return": 1.0}},
                     {"path": "d/lw", "summary": {"attack": "direct", "win_rate": 0.2, "win_rate_ci95": [0.1, 0.3],
                                                  "mean_return": 0.1}}]}
    (tmp_path / "r.json").write_text(json.dumps(run))
    assert main(["leaderboard", f"mine={tmp_path / 'r.json'}", "--out", str(tmp_path / "lb.md")]) == 0
    assert "| mine<br>one adversary | 90.0%" in (tmp_path / "lb.md").read_text()
    assert json.loads((tmp_path / "lb.json").read_text())[0]["worst"]["direct"]["score"] == 0.2
    # a gzipped run reads the same; a missing one is named before anything is read or written
    import gzip

    (tmp_path / "r.json.gz").write_bytes(gzip.compress(json.dumps(run).encode(), mtime=0))
    assert main(["leaderboard", f"mine={tmp_path / 'r.json.gz'}", "--out", str(tmp_path / "gz.md")]) == 0
    assert (tmp_path / "gz.md").read_text().replace("r.json.gz", "r.json").replace("gz.md", "lb.md") == (
        tmp_path / "lb.md").read_text()
    with pytest.raises(SystemExit, match=r"row 'mine': no results file \[.*nope.json'\]"):
        main(["leaderboard", f"mine={tmp_path / 'r.json'}+{tmp_path / 'nope.json'}", "--out", str(tmp_path / "x.md")])
    assert not (tmp_path / "x.md").exists()


def test_claims_are_checked_for_every_team_and_for_the_median_team(tmp_path, tiny_teams):
    from torchrl_marl_attack.experiments.teams import claims_across_teams

    teams = tiny_teams(3)
    grid = Grid.from_dict(GRID, n_agents=3)
    results = run_team_grid(grid, teams, tmp_path / "out", labels=["a", "b", "c"], progress=False)
    returns = sorted(r.get("direct", policy="none")["mean_return"] for r in results.teams.values())
    claims = [{"claim": "clean return at least the lowest team's", "kind": "at_least",
               "cell": {"section": "direct", "policy": "none"}, "metric": "mean_return", "value": returns[0]},
              {"claim": "clean return at least the median team's and a bit", "kind": "at_least",
               "cell": {"section": "direct", "policy": "none"}, "metric": "mean_return", "value": returns[1] + 1e-9}]
    low, above_median = claims_across_teams(claims, results)
    assert low["every_team"] is True and low["median_team"] is True
    assert above_median["every_team"] is False and above_median["median_team"] is False
    assert sum(above_median["per_team"].values()) == sum(r > returns[1] + 1e-9 for r in returns)  # those above it


@pytest.mark.slow
def test_tma_across_teams_runs_the_key_cells_for_every_team_and_writes_the_page(tmp_path):
    """The recipe end to end on two tiny 3m teams, each with its own OWR: every team's cells, the statistics across
    them, the claims per team and for the median team, the page, the marl-eval export and each team's results.json
    (which the leaderboard reads); a team entry without its checkpoint is refused before any battle."""
    import json

    from torchrl_marl_attack.experiments import compose_config
    from torchrl_marl_attack.recipes import config_dir
    from torchrl_marl_attack.recipes.across_teams import across_teams_run

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    team_a, advs_a = tiny_checkpoints(tmp_path / "a")
    team_b, advs_b = tiny_checkpoints(tmp_path / "b")
    teams = f"teams={{a: {{team: '{team_a}', owr: '{advs_a['owr']}'}}, b: {{team: '{team_b}', owr: '{advs_b['owr']}'}}}}"
    out = tmp_path / "out"
    small = ["episodes=2", "l1_caps=[8.33]", "djsma_thetas=[0.3,0.9]", "max_iter=4", "compile=false", "workers=1",
             "query_thetas=[0.9]", "query_max_iter=2", "spsa_directions=4", "reuse=2", "max_queries=12",
             "bootstrap=200", f"output_dir={out}", f"page={tmp_path / 'page.md'}"]
    data = across_teams_run(compose_config(str(config_dir()), "across_teams", [teams, *small]))
    assert data["teams"] == ["a", "b"]
    cells = {r["path"] for r in data["rows"]["win_rate"]}
    assert cells == {"direct/policy=none/v0-s0", "direct/policy=absent/v0-s0", "direct/policy=lw/v0-s0",
                     "direct/policy=owr/v0-s0", "djsma/target=lw/v0-s0", "djsma/target=owr/v0-s0",
                     "budget/max_l1=8.33/v0-s0", "queries/v0-s0"}
    assert all(set(r["teams"]) == {"a", "b"} for r in data["rows"]["mean_return"])
    claims = {c["claim"]: c for c in data["claims"]}
    assert set(claims["clean team >= 95% win"]["per_team"]) == {"a", "b"}
    page = (tmp_path / "page.md").read_text()
    assert "| `djsma/target=owr/v0-s0` |" in page and "## The paper's claims across teams" in page
    assert "](page-spread.png)" in page and (tmp_path / "page-spread.png").stat().st_size > 1000  # the spread figure
    from torchrl_marl_attack.experiments.teams import render_across_teams

    kept = json.loads((out / "across_teams.json").read_text())  # the page is a function of its JSON
    assert render_across_teams(kept, figure="page-spread.png") == page
    assert json.loads((out / "marl_eval.json").read_text())["3m"]["budget/max_l1=8.33/v0-s0"]["team"].keys() == {"a", "b"}
    team_report = json.loads((out / "teams" / "b" / "results.json").read_text())
    assert {c["path"] for c in team_report["cells"]} == cells
    from torchrl_marl_attack.experiments.leaderboard import threat_model_of

    queries = next(c["summary"] for c in team_report["cells"] if c["path"] == "queries/v0-s0")
    assert threat_model_of(queries) == "query-only" and 0 < queries["mean_queries"] <= 12  # the cap holds
    with pytest.raises(ValueError, match=r"teams \['c'\]: each entry is \{team: <checkpoint"):
        across_teams_run(compose_config(str(config_dir()), "across_teams",
                                        ["teams={c: {owr: x.safetensors}}", f"output_dir={tmp_path / 'no'}"]))
    assert not (tmp_path / "no").exists()


@pytest.mark.slow
def test_tma_across_teams_trains_the_owr_of_a_team_given_without_one(tmp_path):
    """A team without ``owr`` is refused before any battle or training; with ``train_missing=true`` its OWR is
    trained against it by the grid's recipe, chosen between best and final on the select stream, and attacks it;
    a second run reuses the chosen checkpoint and every cell."""
    import json

    from torchrl_marl_attack.experiments import compose_config
    from torchrl_marl_attack.pretrained import read_adversary_metadata
    from torchrl_marl_attack.recipes import config_dir
    from torchrl_marl_attack.recipes.across_teams import across_teams_run

    team, _ = tiny_checkpoints(tmp_path)
    out = tmp_path / "out"
    tiny_training = ('grid.adversaries.owr.train=["total_steps=640","eval.interval=640","eval.episodes=4",'
                     '"buffer.warmup=320","env.num_envs=16"]')
    small = [f"teams={{mine: {{team: '{team}'}}}}", tiny_training, "episodes=2", "l1_caps=[8.33]",
             "djsma_thetas=[0.9]", "max_iter=2", "compile=false", "workers=1", "query_thetas=[0.9]",
             "query_max_iter=2", "spsa_directions=4", "reuse=2", "max_queries=12", "bootstrap=50", "figure=false",
             "select_episodes=4", f"output_dir={out}"]
    with pytest.raises(ValueError, match=r"teams \['mine'\] have no owr: .* train_missing=true .*total_steps=640"):
        across_teams_run(compose_config(str(config_dir()), "across_teams", small))
    assert not out.exists()
    for bad, message in (("select_episodes=0", r"select_episodes must be an integer >= 1, got 0"),
                         ("adversary_seed=-1", r"training seed must be an integer >= 0, got -1")):
        with pytest.raises(ValueError, match=message):  # before any training
            across_teams_run(compose_config(str(config_dir()), "across_teams", [*small, "train_missing=true", bad]))
        assert not out.exists()
    cfg = compose_config(str(config_dir()), "across_teams", [*small, "train_missing=true"])
    data = across_teams_run(cfg)
    chosen = out / "teams" / "mine" / "train" / "owr_v0" / "selected.safetensors"
    meta = read_adversary_metadata(chosen)
    assert meta["victim"] == 0 and meta["selection"]["kind"] == "adversary"
    assert meta["selection"]["chosen"].endswith(("best.safetensors", "final.safetensors"))
    owr_cell = json.loads((out / "teams" / "mine" / "cells" / "direct" / "policy=owr" / "v0-s0" / "cell.json").read_text())
    assert owr_cell["spec"]["adversary"] == str(chosen)  # the trained one attacks, not the shipped team's OWR
    assert data["teams"] == ["mine"]
    mtime = chosen.stat().st_mtime_ns
    across_teams_run(cfg)  # resumed: nothing trained, selected or played again
    assert chosen.stat().st_mtime_ns == mtime
