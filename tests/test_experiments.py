"""The grid as data, its run (checks first, resume, dedupe, not-run cells, launchers) and its report,
through the library on the paper's own grid declaration (recipes/config/grid/paper.yaml) at tiny sizes."""

import json
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import torchrl_marl_attack as tma
from torchrl_marl_attack.experiments import (
    CellKey,
    Grid,
    MissingCellError,
    missing_adversaries,
    run_grid,
    write_report,
)
from torchrl_marl_attack.experiments.report import render_table
from torchrl_marl_attack.pretrained import make_adversary_network, save_adversary

from tiny_checkpoints import TINY as TINY_BASE, tiny_checkpoints

CONFIG = str(Path(__file__).resolve().parents[1] / "recipes" / "config")
TINY = [*TINY_BASE, "victims_all=[0,1]"]


def _paper_cfg(team, advs, *overrides):
    with initialize_config_dir(config_dir=CONFIG, version_base=None):
        return compose(config_name="paper", overrides=[f"team={team}", *(f"{k}={v}" for k, v in advs.items()),
                                                      *TINY, *overrides])


def _grid(cfg, n_agents=3) -> Grid:
    return Grid.from_dict(OmegaConf.to_container(cfg.grid, resolve=True), n_agents=n_agents)


def _timeless(summaries: dict) -> str:
    """The summaries as JSON text without their wall times: equal iff bit for bit equal (NaN included)."""
    return json.dumps([(str(k), {f: v for f, v in s.items() if f != "wall_s"}) for k, s in summaries.items()])


def _run(tmp_path, cfg, **kw):
    grid = _grid(cfg)
    results = run_grid(grid, cfg.team, tmp_path / "out", threads=1, progress=False, **kw)
    return grid, results


def test_grid_keys_are_structured_and_found_by_their_fields(tmp_path):
    team, advs = tiny_checkpoints(tmp_path)
    grid = _grid(_paper_cfg(team, advs))
    key = grid.select("jsma", target="owr", theta=0.5)[0].key
    assert key == CellKey("jsma", (("target", "owr"), ("theta", "0.5")), 0, 0)
    assert CellKey.from_dict(key.to_dict()) == key and key.path == "jsma/target=owr/theta=0.5/v0-s0"
    cell = grid.select("jsma", target="owr_obs", theta=0.5)[0]
    assert (cell.spec.target, cell.adversary, cell.spec.crafter_options["theta"]) == ("owr", "owr_obs", 0.5)
    assert [c.key.victim for c in grid.select("victims_djsma", target="lw")] == [0, 1]
    assert grid.labels("table1", "policy")[:3] == ["none", "absent", "random"]
    assert len({c.key for c in grid.cells}) == len(grid.cells)


@pytest.mark.parametrize("mutate, message", [
    (lambda g: g.update(cels={}), r"unknown grid key\(s\) \['cels'\]; valid keys"),
    (lambda g: g["sections"]["jsma"].update(epsiodes=3), r"unknown section 'jsma' key\(s\) \['epsiodes'\]"),
    (lambda g: g["sections"]["jsma"]["spec"]["crafter_options"].update(epsilon=0.3),
     r"option .epsilon. does not apply to crafter .jsma."),
    (lambda g: g["sections"]["table1"]["axes"]["policy"].update(worst={"threat": "direct", "target": "worst"}),
     r"unknown target policy 'worst'"),
    (lambda g: g.update(victims=[7]), r"victim 7 is outside the team of 3 agents"),
    (lambda g: g["sections"]["jsma"]["spec"].update(victim=1), r"spec sets 'victim', which the grid sets"),
    (lambda g: g["sections"]["jsma"].update(episodes=0), r"episodes must be an integer >= 1, got 0"),
    (lambda g: g["adversaries"]["ow"].update(policy="lw"), r"policy 'lw' is not a learned target policy"),
    (lambda g: g["sections"]["fgsm"]["axes"]["epsilon"].update(values=[]), r"values must be a non-empty list"),
])
def test_grid_refuses_bad_declarations(tmp_path, mutate, message):
    team, advs = tiny_checkpoints(tmp_path)
    g = OmegaConf.to_container(_paper_cfg(team, advs).grid, resolve=True)
    mutate(g)
    with pytest.raises(ValueError, match=message):
        Grid.from_dict(g, n_agents=3)


def test_run_reuses_finished_cells_dedupes_and_reports_not_run(tmp_path):
    team, advs = tiny_checkpoints(tmp_path)
    cfg = _paper_cfg(team, advs)
    grid, first = _run(tmp_path, cfg)
    # victim 1 has no OWR adversary (the test's are for victim 0): explicit not-run cells, with the reason
    not_run = {str(k): why for k, why in first.not_run.items()}
    assert set(not_run) == {"victims_direct/target=owr/v1-s0", "victims_djsma/target=owr/v1-s0"}
    assert all("victim 1" in why and "train_adversary.py victim=1" in why for why in not_run.values())
    assert missing_adversaries(grid, str(team), {"owr": [str(advs["owr"])]}) == [("owr", 1)]
    # the victim-0 cells of the per-victim sections are the same attacks as Table 1's / d-JSMA's: run once
    run_keys = len(grid.cells) - len(not_run)
    assert len(first.summaries) == run_keys and first.cells_run == run_keys - 4
    assert first.get("victims_direct", victim=0, target="lw") == first.get("table1", policy="lw")
    out = tmp_path / "out"
    assert not list(out.rglob("*.tmp"))
    # a second run reuses everything; a cell without its completion mark runs again (and only it)
    (out / "cells" / "jsma" / "target=lw" / "theta=0.5" / "v0-s0" / "cell.json").unlink()
    _, second = _run(tmp_path, cfg)
    assert (second.cells_run, second.cells_reused) == (1, run_keys - 1)
    assert _timeless(second.summaries) == _timeless(first.summaries)  # the rerun cell too, bit for bit
    # other settings are not reused: Table 1's battles (and the per-victim direct cells with them)
    _, third = _run(tmp_path, _paper_cfg(team, advs, "episodes.table1=4"))
    assert third.cells_run == 9 + 1  # table1's nine rows and victims_direct lw for victim 1 (v0: table1's; owr v1: not run)
    # nor a checkpoint retrained in place: every cell that used the OWR_OBS adversary runs again
    env = tma.make_env("3m", num_envs=1)
    save_adversary(advs["owr_obs"], make_adversary_network(env.layout.size, env.n_actions, [16]), map_name="3m",
                   victim=0, obs_dim=env.layout.size, n_actions=env.n_actions, num_cells=[16], lambda_=0.05,
                   team=str(team))
    _, fourth = _run(tmp_path, _paper_cfg(team, advs, "episodes.table1=4"))
    assert fourth.cells_run == 3  # table1 owr_obs, jsma 0.5 + owr_obs, djsma + owr_obs


def _row(report: str, section: str, label: str) -> list[str]:
    text = report.split(f"\n## {section}", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in text.splitlines() if line.startswith(f"| {label} |")]
    assert len(rows) == 1, f"expected one row {label!r} in {section!r}, found {len(rows)}"
    return [c.strip() for c in rows[0].strip("|").split("|")]


def _first(text: str) -> float:
    return float(text.split()[0].rstrip("%"))


def test_report_is_rendered_from_the_cells(tmp_path):
    team, advs = tiny_checkpoints(tmp_path)
    cfg = _paper_cfg(team, advs)
    grid, results = _run(tmp_path, cfg)
    out = tmp_path / "out"
    written = write_report(results, grid.report, out, command="test", figures=True)
    report = (out / "REPORT.md").read_text()
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk["meta"] == json.loads(json.dumps(written["meta"]))
    for figure in ("jsma_theta.png", "fgsm_epsilon.png", "l1_distribution.png", "gradient_heatmap.png"):
        assert (out / figure).stat().st_size > 0
    by_path = {c["path"]: c["summary"] for c in on_disk["cells"]}
    labels = {"none": "none (clean team)", "lw": "Local Worst (LW)", "owr": "OWR, victim's view + state (ours)",
              "absent": "victim absent (diagnostic, ours)"}
    for policy, label in labels.items():  # Table 1: reward and win of each row, from results.json's cells
        cell = by_path[f"table1/policy={policy}/v0-s0"]
        row = _row(report, "Table 1", label)
        assert _first(row[3]) == pytest.approx(round(cell["mean_return"], 2))
        assert _first(row[4]) == pytest.approx(round(100 * cell["win_rate"], 1))
    clean = by_path["table1/policy=none/v0-s0"]["mean_return"]
    row = _row(report, "Table 3", "d-JSMA+OWR")  # reduction against the clean team
    djo = by_path["djsma/target=owr/v0-s0"]
    assert _first(row[3]) == pytest.approx(round(clean - djo["mean_return"], 2))
    assert _first(row[4]) == pytest.approx(round(djo["mean_l1"], 2))
    assert "Left out (not in this grid): d-JSMA+OW;" in report  # ow is not among this grid's targets
    # Table 2 is a matrix: one column per target, the paper's number in parentheses
    assert _row(report, "Table 2: team win rate", "JSMA, theta 0.5")[1].endswith("(0.0%)")
    # the per-victim table: victim 1's OWR cells say 'not run' and why
    v1 = _row(report, "Every agent as victim", "1")
    assert v1[2] == "not run" and v1[4] == "not run" and v1[1] != "not run"
    assert "`victims_djsma/target=owr/v1-s0`: no owr adversary for victim 1" in report
    # the time table counts each computation once (here every one ran now): as many as run_grid ran
    timing = report.split("## Time by kind of cell", 1)[1].split("\n## ", 1)[0]
    rows = [line.strip("|").split("|") for line in timing.splitlines() if line.startswith("| ") and "---" not in line]
    assert sum(int(r[2]) for r in rows[1:]) == results.cells_run
    checks = {c["claim"]: c for c in on_disk["derived"]["checks"]}
    assert checks["clean team >= 95% win"]["holds"] == (by_path["table1/policy=none/v0-s0"]["win_rate"] >= 0.95)
    for check in checks.values():  # a failing claim gives its reason, a holding one none
        assert bool(check["why_not"]) == (check["holds"] is False)
    # the docs page of the same run, from results.json alone: the same tables and claims as REPORT.md
    from torchrl_marl_attack.experiments.pages import render_results_page, results_from_json

    page = render_results_page(on_disk, "results.json", "tma results-page results.json --out page.md")
    shape = "## The paper's shape, checked"
    tables = lambda text: text.split("\n## ", 1)[1].split("\n## Figures", 1)[0].split(shape, 1)[0]  # noqa: E731
    claims = lambda text: text.split(shape, 1)[1].split("\n## ", 1)[0]  # noqa: E731
    assert tables(page).strip() == tables(report).strip() and claims(page) == claims(report)
    assert "Generated by `tma results-page results.json --out page.md` from `results.json`" in page
    assert results_from_json(on_disk).summaries == results.summaries
    with pytest.raises(ValueError, match=r"not a grid's results.json: it has no \['cells', 'report'\]"):
        results_from_json({"meta": {}})


def test_a_row_the_grid_lacks_is_an_error_unless_optional(tmp_path):
    team, advs = tiny_checkpoints(tmp_path)
    cfg = _paper_cfg(team, advs, "targets=[lw]", "sweep_targets=[lw]", "victims_all=[0]", "victim_targets=[lw]")
    grid, results = _run(tmp_path, cfg)
    table = {"title": "t", "rows": [{"label": "x", "cell": {"section": "djsma", "target": "owr"}}],
             "columns": [{"header": "win", "metric": "win_rate", "format": "pct"}]}
    with pytest.raises(MissingCellError, match=r"0 cells of the grid match .*'target': 'owr'"):
        render_table(table, results)
    assert "Left out (not in this grid): x." in "\n".join(render_table({**table, "optional": True}, results))


def test_ray_launcher_writes_the_same_cells_as_local(tmp_path):
    ray = pytest.importorskip("ray", reason="Ray is an optional extra: pip install -e '.[ray]'")
    team, advs = tiny_checkpoints(tmp_path)
    cfg = _paper_cfg(team, advs, "victims_all=[0]")
    grid = _grid(cfg)
    local = run_grid(grid, cfg.team, tmp_path / "local", threads=1, progress=False)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        remote = run_grid(grid, cfg.team, tmp_path / "ray", threads=1, progress=False, launcher="ray")
    finally:
        ray.shutdown()
    assert remote.summaries.keys() == local.summaries.keys()
    assert _timeless(remote.summaries) == _timeless(local.summaries)  # bit for bit, wall time aside
    for key in local.summaries:
        assert (tmp_path / "ray" / "cells" / key.path / "cell.json").read_text() == \
            (tmp_path / "local" / "cells" / key.path / "cell.json").read_text()


def test_worker_processes_write_the_same_cells_as_one_process(tmp_path):
    import torchrl_marl_attack as tma

    # a map registered in this process only: the spawned workers must know it too
    tma.register_map(tma.MapSpec("test_workers_3m", allies=("marine",) * 3, enemies=("marine",) * 2,
                                 episode_limit=30), overwrite=True)
    team, advs = tiny_checkpoints(tmp_path, "test_workers_3m")
    cfg = _paper_cfg(team, advs, "victims_all=[0]", "targets=[lw]", "sweep_targets=[lw]")
    grid = _grid(cfg)
    local = run_grid(grid, cfg.team, tmp_path / "local", threads=1, progress=False)
    pool = run_grid(grid, cfg.team, tmp_path / "pool", threads=1, progress=False, workers=2)
    assert pool.summaries.keys() == local.summaries.keys() and pool.cells_run == local.cells_run > 1
    assert _timeless(pool.summaries) == _timeless(local.summaries)  # bit for bit, wall time aside
    for key in local.summaries:
        assert (tmp_path / "pool" / "cells" / key.path / "cell.json").read_text() == \
            (tmp_path / "local" / "cells" / key.path / "cell.json").read_text()
    again = run_grid(grid, cfg.team, tmp_path / "pool", threads=1, progress=False, workers=2)  # resumed: nothing runs
    assert again.cells_run == 0 and again.cells_reused == len(local.summaries)


@pytest.mark.parametrize("kwargs, message", [
    ({"workers": 0}, r"workers must be an integer >= 1, got 0"),
    ({"workers": 2, "launcher": "ray"}, r"workers=2 is for launcher='local'"),
])
def test_run_grid_refuses_bad_workers_before_any_battle(tmp_path, kwargs, message):
    team, advs = tiny_checkpoints(tmp_path)
    cfg = _paper_cfg(team, advs, "victims_all=[0]", "targets=[lw]", "sweep_targets=[lw]")
    with pytest.raises(ValueError, match=message):
        run_grid(_grid(cfg), cfg.team, tmp_path / "out", threads=1, progress=False, **kwargs)
    assert not (tmp_path / "out").exists()


def test_compare_runs_puts_the_cells_of_several_grids_side_by_side_and_says_what_one_lacks(tmp_path):
    import json

    from torchrl_marl_attack.experiments import compare_runs

    def run(name, cells, defence=None):
        out = tmp_path / name
        out.mkdir()
        (out / "results.json").write_text(json.dumps({"meta": {"defence": defence}, "cells": [
            {"path": p, "key": {"section": p.split("/")[0], "labels": labels, "victim": 0, "seed": 0},
             "summary": {"win_rate": w, "win_rate_ci95": [w - 0.1, w + 0.1], "checkpoint": name}}
            for p, labels, w in cells]}))
        return str(out)

    a = run("a", [("clean/v0-s0", {}, 0.9), ("djsma/cap=None/v0-s0", {"cap": None}, 0.1)])
    b = run("b", [("clean/v0-s0", {}, 0.95), ("aware/v0-s0", {}, 0.6)],
            defence={"detector": "d.safetensors", "quarantine": True})
    table = compare_runs({"undefended": a, "defended": b})
    assert "| aware | not run | 60.0% (50.0-70.0) |\n| djsma (cap none) |" in table  # b's own cell, in b's order
    assert "Teams: undefended: `a`; defended: `b` behind detector `d.safetensors` with quarantine" in table
    assert "| clean | 90.0% (80.0-100.0) | 95.0% (85.0-105.0) |" in table
    assert "| djsma (cap none) | 10.0% (0.0-20.0) | not run |" in table
    with pytest.raises(FileNotFoundError, match="run 'c': no results.json"):
        compare_runs({"c": str(tmp_path)})
    # a run's file itself, plain or gzip-compressed (as the docs keep them), reads as its folder does
    import gzip

    packed = tmp_path / "b.json.gz"
    packed.write_bytes(gzip.compress((tmp_path / "b" / "results.json").read_bytes(), mtime=0))
    assert compare_runs({"undefended": a + "/results.json", "defended": str(packed)}) == table
    from torchrl_marl_attack.experiments.compare import compare_page

    page = compare_page({"undefended": a, "defended": b}, title="T", note="N", command="tma compare-runs x")
    assert page == "# T\n\nGenerated by `tma compare-runs x` from the runs' results files (every cell's summary as " \
                   "its run wrote it).\n\nN\n\n" + table


def test_a_partial_report_keeps_the_rows_of_the_sections_it_ran():
    from torchrl_marl_attack.experiments import Grid, GridResults, render_report

    grid = Grid.from_dict({"victims": [0], "seeds": [0], "sections": {"clean": {"episodes": 4,
                                                                                "spec": {"threat": "none"}}}})
    summary = {"win_rate": 0.75, "win_rate_ci95": [0.3, 0.95], "mean_return": 1.0}
    results = GridResults(grid, {grid.cells[0].key: summary})
    decl = {"title": "r", "tables": [
        {"title": "both", "rows": [{"label": "clean", "cell": {"section": "clean"}},
                                   {"label": "absent", "cell": {"section": "absent"}}],
         "columns": [{"header": "win", "metric": "win_rate", "format": "pct"}]},
        {"title": "absent only", "rows": [{"label": "absent", "cell": {"section": "absent"}}],
         "columns": [{"header": "win", "metric": "win_rate", "format": "pct"}]}]}
    text, _ = render_report(results, decl, partial=True)
    assert "| clean | 75.0% |" in text and "| absent |" not in text
    assert 'Left out with the sections this run did not include: 1 row(s) of "both"; absent only.' in text
