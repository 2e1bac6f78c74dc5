"""A team axis for the grid, and statistics across teams.

:func:`run_team_grid` runs one :class:`~torchrl_marl_attack.experiments.Grid` for several teams (several training
seeds of one recipe, say), each team with its own adversaries, each in its own folder
(``<output_dir>/teams/<label>/cells/...``), resumable per cell as :func:`~torchrl_marl_attack.experiments.run_grid`
is. Every team is checked (its task, the grid's cells against it) before the first battle of any.

:func:`across_teams` summarises one metric of every cell over the teams, as deep-RL evaluation practice asks of
several independently trained agents (Agarwal et al. 2021, *Deep RL at the edge of the statistical precipice*): the
per-team values, their median and interquartile mean (IQM), each with a 95% bootstrap interval over teams (the
percentile bootstrap of rliable's ``get_interval_estimates`` for one task, where its stratified bootstrap resamples
the runs of each task: here the teams of the one task). Why our own: rliable pulls in arch and scipy for three lines
of numpy; :func:`iqm` and :func:`bootstrap_ci` are those lines, checked in the tests against a hand computation.

    >>> import numpy as np
    >>> round(iqm(np.array([0.0, 1.0, 2.0, 3.0, 100.0])), 3)   # the middle half: 1, 2, 3
    2.0
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["TeamGridResults", "run_team_grid", "across_teams", "iqm", "bootstrap_ci", "check_teams", "marl_eval_json",
           "median_team", "claims_across_teams", "render_across_teams", "spread_figure", "write_across_teams"]


def iqm(values) -> float:
    """The interquartile mean: the mean of the middle 50% (scipy's ``trim_mean(values, 0.25)``, as rliable's IQM)."""
    x = np.sort(np.asarray(values, dtype=np.float64).ravel())
    n = len(x)
    if n == 0:
        raise ValueError("iqm needs at least one value")
    cut = int(math.floor(0.25 * n))
    return float(x[cut:n - cut].mean())


def bootstrap_ci(values, statistic, reps: int = 2000, seed: int = 0, level: float = 0.95) -> list[float]:
    """The percentile bootstrap interval of ``statistic`` over ``values`` (resampled with replacement, ``reps``
    times, from a seeded generator): the same interval for the same inputs."""
    x = np.asarray(values, dtype=np.float64).ravel()
    if len(x) == 0:
        raise ValueError("bootstrap_ci needs at least one value")
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, len(x), size=(reps, len(x)))
    stats = np.array([statistic(x[d]) for d in draws])
    lo, hi = np.quantile(stats, [(1 - level) / 2, 1 - (1 - level) / 2])
    return [float(lo), float(hi)]


def _label(team, i: int) -> str:
    if isinstance(team, str):
        return Path(team).stem if not team.startswith("pretrained:") else team.split(":", 1)[1]
    if isinstance(team, dict):
        return str(team.get("label") or f"team{i}")
    return str(getattr(team, "label", f"team{i}"))


def check_teams(teams, labels=None) -> list[str]:
    """The teams' labels, or a ValueError for an empty list, a team given twice, labels that collide, or teams of
    different maps or tasks; nothing is built or played."""
    from torchrl_marl_attack.teams.resolve import team_source

    teams = list(teams or [])
    if not teams:
        raise ValueError("teams must list at least one team (a checkpoint, a team card, ...)")
    labels = list(labels) if labels is not None else [_label(t, i) for i, t in enumerate(teams)]
    if len(labels) != len(teams):
        raise ValueError(f"{len(labels)} labels for {len(teams)} teams")
    sources = [team_source(t) for t in teams]
    keys = [s.path or repr(s.data) if s.form != "object" else id(s.obj) for s in sources]
    twice = sorted({labels[i] for i, k in enumerate(keys) if keys.index(k) != i})
    if twice:
        raise ValueError(f"team(s) {twice} are listed twice; give each team once")
    if len(set(labels)) != len(labels):
        raise ValueError(f"team labels {labels} are not distinct; name each team (labels=[...])")
    tasks = {s.metadata["map"] for s in sources}
    if len(tasks) > 1:
        raise ValueError(f"the teams play different maps or tasks {sorted(tasks)}; one grid compares teams of one task")
    return labels


@dataclass
class TeamGridResults:
    """Each team's :class:`~torchrl_marl_attack.experiments.GridResults`, by label, in the order given."""

    grid: object
    teams: dict = field(default_factory=dict)

    def per_team(self, section: str, metric: str, **labels) -> dict[str, float | None]:
        """``metric`` of the one matching cell for each team (None where it was not run)."""
        out = {}
        for label, results in self.teams.items():
            summary = results.get(section, **labels)
            out[label] = None if summary is None else summary.get(metric)
        return out


def run_team_grid(grid, teams, output_dir, *, labels=None, adversaries: dict | None = None, **run) -> TeamGridResults:
    """Runs ``grid`` for every team of ``teams`` (checkpoints, team cards, ...), each in
    ``<output_dir>/teams/<label>/``; ``adversaries``: label -> that team's adversary overrides (as
    :func:`~torchrl_marl_attack.experiments.run_grid` takes them); ``run``: run_grid's other options.
    The teams (their tasks, labels, adversaries) are checked before the first battle of any, each team's cells
    before its own first battle; a finished cell of a team is reused."""
    from torchrl_marl_attack.experiments.run import run_grid

    labels = check_teams(teams, labels)
    unknown = sorted(set(adversaries or {}) - set(labels))
    if unknown:
        raise ValueError(f"adversaries name team(s) {unknown} that are not in the teams {labels}")
    out = Path(output_dir)
    run.setdefault("progress", True)
    from torchrl_marl_attack.experiments.run import missing_adversaries

    for team, label in zip(teams, labels):
        missing_adversaries(grid, team, (adversaries or {}).get(label))
    results = TeamGridResults(grid)
    for team, label in zip(teams, labels):
        if run["progress"]:
            print(f"team {label}:", flush=True)
        results.teams[label] = run_grid(grid, team, out / "teams" / label, adversaries=(adversaries or {}).get(label),
                                        **run)
    return results


def across_teams(results: TeamGridResults, metric: str = "win_rate", reps: int = 2000, seed: int = 0) -> list[dict]:
    """Per cell of the grid: ``metric`` of every team, its median and IQM over the teams with 95% bootstrap
    intervals, and the number of teams with the cell; cells that no team ran are left out."""
    rows = []
    for cell in results.grid.cells:
        values = {}
        for label, r in results.teams.items():
            summary = r.summaries.get(cell.key)
            if summary is not None and summary.get(metric) is not None:
                values[label] = float(summary[metric])
        if not values:
            continue
        x = np.array(list(values.values()))
        rows.append({"key": cell.key.to_dict(), "path": cell.key.path, "metric": metric, "teams": values,
                     "n_teams": len(values), "median": float(np.median(x)),
                     "median_ci95": bootstrap_ci(x, np.median, reps, seed), "iqm": iqm(x),
                     "iqm_ci95": bootstrap_ci(x, iqm, reps, seed)})
    return rows


def marl_eval_json(results: TeamGridResults, output_dir, algorithm: str = "team") -> dict:
    """The per-battle records of every team's cells in marl-eval's raw-data layout (``environment -> task ->
    algorithm -> run -> {"step_1": {...}, "absolute_metrics": {...}}``, each metric a list over episodes), for
    marl-eval's and rliable's tools: the environment is the grid's task, each *task* a cell (its path), each *run*
    a team; the metrics ``return`` and, where the task has a win, ``win_rate`` (1 or 0 per battle), from each cell's
    ``battles.npz`` under ``output_dir`` (as :func:`run_team_grid` wrote them)."""
    from torchrl_marl_attack.experiments.run import BATTLES_FILE, read_battle_records

    out: dict = {}
    for label, r in results.teams.items():
        env = r.team_source.metadata["map"] if r.team_source is not None else "task"
        for cell in results.grid.cells:
            path = Path(output_dir) / "teams" / label / "cells" / cell.key.path / BATTLES_FILE
            if cell.key not in r.summaries or not path.exists():
                continue
            rec = read_battle_records(path)
            metrics = {"return": [float(v) for v in rec["return"]]}
            if "won" in rec:
                metrics["win_rate"] = [float(v) for v in rec["won"]]
            run = {"step_1": {"step_count": 0, **metrics}, "absolute_metrics": metrics}
            out.setdefault(env, {}).setdefault(cell.key.path, {}).setdefault(algorithm, {})[label] = run
    return out


def median_team(results: TeamGridResults):
    """A :class:`~torchrl_marl_attack.experiments.GridResults` whose every cell's numeric summary field is the median
    over the teams that ran it (other fields: the first team's): the "median team" a claim is checked on."""
    import copy

    from torchrl_marl_attack.experiments.run import GridResults

    first = next(iter(results.teams.values()))
    summaries = {}
    for cell in results.grid.cells:
        ran = [r.summaries[cell.key] for r in results.teams.values() if cell.key in r.summaries]
        if not ran:
            continue
        merged = copy.deepcopy(ran[0])
        for k, v in ran[0].items():
            values = [s.get(k) for s in ran]
            if all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in values):
                merged[k] = float(np.median(values))
        summaries[cell.key] = merged
    return GridResults(results.grid, summaries, dict(first.not_run), team="median team")


def claims_across_teams(claims: list[dict], results: TeamGridResults) -> list[dict]:
    """Each claim checked on every team and on the median team (:func:`median_team`): ``{claim, per_team: {label:
    True/False/None}, every_team, median_team}`` (``every_team`` None where some team did not run its cells)."""
    from torchrl_marl_attack.experiments.report import _Ctx, check_claims

    decl = results.grid.report or {}  # its baseline (a reduction's reference) and its explanations' texts
    check = lambda r: check_claims(claims, r, _Ctx(r, decl))  # noqa: E731
    per_team = {label: check(r) for label, r in results.teams.items()}
    median = check(median_team(results))
    out = []
    for i, claim in enumerate(claims):
        holds = {label: checked[i]["holds"] for label, checked in per_team.items()}
        every = None if any(h is None for h in holds.values()) else all(holds.values())
        out.append({"claim": claim["claim"], "per_team": holds, "every_team": every,
                    "median_team": median[i]["holds"], "median_measured": median[i]["measured"]})
    return out


def _fmt(metric: str, value) -> str:
    if value is None:
        return "-"
    return f"{100 * value:.1f}%" if metric == "win_rate" else f"{value:.2f}"


def render_across_teams(data: dict, figure: str | None = None) -> str:
    """The Markdown page of :func:`write_across_teams`'s JSON (``{title, command, note, teams, rows, claims}``): per
    cell the median and IQM over the teams with their bootstrap intervals and every team's value; per claim, whether
    it holds for every team, for the median team, and for each; ``figure``: an image beside the page (the per-team
    spread of each cell, :func:`spread_figure`) to show under the win-rate table. A pure function of ``data``: the
    page is rendered again from its kept JSON in the tests."""
    labels, rows, claims, note = list(data["teams"]), data["rows"], data.get("claims") or [], data.get("note")
    lines = [f"# {data['title']}", "", f"Generated by `{data['command']}`. {len(labels)} teams: "
             f"{', '.join(f'`{x}`' for x in labels)}; the median and the interquartile mean (IQM) over the teams, each "
             "with a 95% percentile-bootstrap interval over the teams (seeded); every team's own value beside them. "
             "Each team's cells are its own run of the grid (per-battle records in "
             "`teams/<label>/cells/.../battles.npz`).", ""]
    if note:
        lines += [note, ""]
    names = {"win_rate": "Win rate", "mean_return": "Return", "mean_l1": "Mean L1 per attacked step"}
    for metric, metric_rows in rows.items():
        if not metric_rows:
            continue
        lines += [f"## {names.get(metric, metric)}", "", "| cell | median (95% CI) | IQM (95% CI) | " + " | ".join(labels)
                  + " |", "|---" * (3 + len(labels)) + "|"]
        for r in metric_rows:
            lo, hi = r["median_ci95"]
            ilo, ihi = r["iqm_ci95"]
            lines.append(f"| `{r['path']}` | {_fmt(metric, r['median'])} ({_fmt(metric, lo)}-{_fmt(metric, hi)}) | "
                         f"{_fmt(metric, r['iqm'])} ({_fmt(metric, ilo)}-{_fmt(metric, ihi)}) | "
                         + " | ".join(_fmt(metric, r["teams"].get(x)) for x in labels) + " |")
        lines.append("")
        if metric == "win_rate" and figure:
            lines += [f"![The win rate of every team in each cell; the bar: the median over the teams]({figure})", ""]
    if claims:
        shown = {True: "yes", False: "no", None: "not run"}
        lines += ["## The paper's claims across teams", "",
                  "| claim | every team | median team | median team's figure | " + " | ".join(labels) + " |",
                  "|---" * (4 + len(labels)) + "|"]
        for c in claims:
            lines.append(f"| {c['claim']} | {shown[c['every_team']]} | {shown[c['median_team']]} | "
                         f"{c['median_measured']} | " + " | ".join(shown[c['per_team'].get(x)] for x in labels) + " |")
        lines.append("")
    return "\n".join(lines)


def spread_figure(data: dict, path, metric: str = "win_rate") -> None:
    """The per-team spread of each cell (a PNG at ``path``, written atomically): one row per cell, one dot per team
    (labelled in the legend), a bar at the median over the teams."""
    from torchrl_marl_attack.experiments.figures import _plt, _save

    rows = data["rows"].get(metric) or []
    if not rows:
        raise ValueError(f"no rows of metric {metric!r} to draw; rows: {sorted(data['rows'])}")
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 0.42 * len(rows) + 1.2))
    labels = list(data["teams"])
    markers = "osD^vP*Xh<>"
    scale = 100.0 if metric == "win_rate" else 1.0
    for i, label in enumerate(labels):
        ys = [j for j, r in enumerate(rows) if r["teams"].get(label) is not None]
        xs = [scale * rows[j]["teams"][label] for j in ys]
        ax.scatter(xs, [y + 0.08 * (i - (len(labels) - 1) / 2) for y in ys], marker=markers[i % len(markers)],
                   s=26, label=label, alpha=0.85)
    for j, r in enumerate(rows):
        ax.plot([scale * r["median"]] * 2, [j - 0.35, j + 0.35], color="black", lw=1.5)
    ax.set_yticks(range(len(rows)), [r["path"] for r in rows], fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("team win rate (%)" if metric == "win_rate" else metric)
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    _save(fig, Path(path))


def write_across_teams(results: TeamGridResults, output_dir, *, command: str, metrics=("win_rate", "mean_return",
                       "mean_l1"), reps: int = 2000, page=None, note: str | None = None, figure: bool = True) -> dict:
    """``across_teams.json`` (the rows per metric, the claims across teams, the page's title, command and note),
    ``ACROSS_TEAMS.md`` and marl-eval's ``marl_eval.json`` in ``output_dir`` (and the page at ``page``), each written
    atomically; with ``figure``, the per-team spread of the win rate (:func:`spread_figure`) beside each page as
    ``<page stem>-spread.png``. Returns the JSON."""
    from torchrl_marl_attack.utils import atomic_json, atomic_write

    out = Path(output_dir)
    rows = {m: across_teams(results, m, reps=reps) for m in metrics}
    claims = claims_across_teams(results.grid.report.get("claims", []), results)
    title = results.grid.report.get("title", "Across teams")
    data = {"title": title, "command": command, "note": note, "teams": list(results.teams), "rows": rows,
            "claims": claims}
    atomic_json(data, out / "across_teams.json")
    atomic_json(marl_eval_json(results, out), out / "marl_eval.json")
    for path in [out / "ACROSS_TEAMS.md"] + ([Path(page)] if page else []):
        drawn = None
        if figure and rows.get("win_rate"):
            drawn = f"{path.stem}-spread.png"
            spread_figure(data, path.parent / drawn)
        text = render_across_teams(data, figure=drawn)
        atomic_write(path, lambda tmp, text=text: Path(tmp).write_text(text))
    return data
