"""One table across several finished grids of the same cells: the "defence x attack" table.

Each defended team has its own adaptive grid run (``recipes/robustness.py --config-name defences``: attacks
built against it); :func:`compare_runs` puts their cells side by side, one row per cell of any run
(in grid order), one column per run, so that a defence is read against the undefended team
on the same battles (same seed and stream) and the same attack settings::

    from torchrl_marl_attack.experiments.compare import compare_runs
    print(compare_runs({"undefended": "outputs/defences/undefended", "ATLA": "outputs/defences/atla"}))  # doctest: +SKIP

``recipes/compare_runs.py`` writes it to a file.

A cell one run lacks is "not run" in its column, never a dropped row.
"""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["compare_runs"]


def _cell_label(key: dict) -> str:
    labels = ", ".join(f"{a} {'none' if v in (None, 'None') else v}" for a, v in key["labels"].items())
    return key["section"] + (f" ({labels})" if labels else "")


def _fmt(summary: dict | None, metric: str) -> str:
    if summary is None or summary.get(metric) is None:
        return "not run"
    value = summary[metric]
    ci = summary.get(f"{metric}_ci95")
    if metric.endswith("_rate"):
        return f"{100 * value:.1f}%" + (f" ({100 * ci[0]:.1f}-{100 * ci[1]:.1f})" if ci else "")
    return f"{value:.2f}"


def compare_runs(runs: dict, metric: str = "win_rate", title: str | None = None) -> str:
    """A Markdown table of ``metric`` (default the win rate with its 95% interval) for every cell of ``runs``
    (the cells of all runs, each where its grid has it; "not run" in a column that lacks it).

    Args:
        runs: ``{column label: output_dir of a finished grid}`` (each with its ``results.json``).
        metric: a summary field of the cells.
        title: a heading above the table.
    """
    if not runs:
        raise ValueError("compare_runs needs at least one run {label: output_dir}")
    loaded, configs = {}, {}
    for label, path in runs.items():
        file = Path(path) / "results.json"
        if not file.exists():
            raise FileNotFoundError(f"run {label!r}: no results.json in {path} (run its grid first)")
        data = json.loads(file.read_text())
        loaded[label] = {c["path"]: c for c in data["cells"]}
        config = data.get("config") or {}
        first_cell = next(iter(data["cells"]), {})
        team = config.get("team") or first_cell.get("summary", {}).get("checkpoint")
        defence = (data.get("meta") or {}).get("defence")
        configs[label] = f"`{team}`" + ("" if not defence else f" behind detector `{defence['detector']}`"
                                          + (" with quarantine" if defence.get("quarantine") else ""))
    order: list = []  # every run's cells, in grid order: a later run's extra cells after their predecessor there
    cells: dict = {}
    for run in loaded.values():
        at = -1
        for path, cell in run.items():
            if path in cells:
                at = order.index(path)
                continue
            at += 1
            order.insert(at, path)
            cells[path] = cell
    lines = ([f"### {title}", ""] if title else []) + ["| cell | " + " | ".join(loaded) + " |",
                                                       "|---|" + "---|" * len(loaded)]
    for path in order:
        cell = cells[path]
        row = [_fmt(loaded[label].get(path, {}).get("summary"), metric) for label in loaded]
        lines.append(f"| {_cell_label(cell['key'])} | " + " | ".join(row) + " |")
    teams = {label: team for label, team in configs.items()}
    lines += ["", "Teams: " + "; ".join(f"{label}: {team}" for label, team in teams.items())]
    return "\n".join(lines) + "\n"

