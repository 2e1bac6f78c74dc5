"""A robustness leaderboard: one row per team (and per team behind a defence), from finished runs.

Each run is a report's ``results.json`` (``tma robustness``, ``tma paper``, a defended grid). Its row: the clean
team's score, and for each threat model the worst case over the run's cells of that threat model, with the cell
that gave it and its 95% interval, as RobustBench reports (clean, robust) at a stated threat model and budget. The
score is the win rate where the task has one, else the mean return. The threat models (:data:`THREAT_MODELS`):

* ``direct``: the victim's action replaced by a target policy's (the two-step attack's upper bound);
* ``white-box, L1 <= c``: observation attacks with a per-step L1 cap of ``c`` (``max_l1``), white-box access;
  ``white-box, no L1 cap``: those without one (FGSM and it-FGSM, Linf-bounded, among them);
* ``query-only``: observation attacks with values only (``access="queries"``).

A threat model with no cell in a run is ``-`` there: worst cases are over what each run measured, and the page
names each row's run. A row may be several runs of one team, each with an adversary of another training seed
(``LABEL=a/results.json+b/results.json``): its worst case is over all of them (an adaptive attack's strength is the
best of its training runs), its clean score the first run's, and the row says how many adversaries it took the worst
of; a row of one run says it uses one adversary.

    tma leaderboard LABEL=RUN/results.json ... --out leaderboard.md   # or python -m torchrl_marl_attack.experiments.leaderboard
    tma leaderboard shipped=seed0/results.json+seed1/results.json+seed2/results.json --out leaderboard.md
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["THREAT_MODELS", "leaderboard", "leaderboard_page", "render_leaderboard", "threat_model_of", "main"]

THREAT_MODELS = ("direct", "white-box, L1 <= 8.33", "white-box, L1 <= 16", "white-box, L1 <= 30", "white-box, no L1 cap",
                 "query-only")


def threat_model_of(summary: dict) -> str | None:
    """The leaderboard's threat model of one cell's summary (None: the clean team, or a cell it does not rank)."""
    attack = summary.get("attack")
    if attack == "direct":
        return "direct"
    if attack != "perturb":
        return None
    if (summary.get("access") or "white_box") == "queries":
        return "query-only"
    if (summary.get("access") or "white_box") != "white_box":
        return None
    cap = (summary.get("crafter_options") or {}).get("max_l1")
    if cap is None:
        return "white-box, no L1 cap"
    for name in THREAT_MODELS:
        if name.startswith("white-box, L1 <= ") and abs(float(name.split("<= ")[1]) - float(cap)) < 1e-9:
            return name
    return f"white-box, L1 <= {cap:g}"


def _score(summary: dict) -> tuple[str, float, list | None]:
    if summary.get("win_rate") is not None:
        return "win_rate", float(summary["win_rate"]), summary.get("win_rate_ci95")
    return "mean_return", float(summary["mean_return"]), summary.get("mean_return_ci95")


def leaderboard(runs: dict[str, dict]) -> list[dict]:
    """``runs``: label -> a report's ``results.json`` (loaded). One row each: ``clean`` and, per threat model, the
    worst cell (``{"score", "ci95", "cell"}``), sorted by the worst case over every threat model, most robust first."""
    rows = []
    for label, results in runs.items():
        several = list(results) if isinstance(results, (list, tuple)) else [results]
        if not several:
            raise ValueError(f"row {label!r} has no run")
        results = several[0]
        cells = [c for c in results["cells"] if c.get("summary")]
        for i, other in enumerate(several[1:], start=2):  # the same team against other adversaries: their cells too
            cells += [{**c, "path": f"run {i}: {c['path']}"} for c in other["cells"] if c.get("summary")
                      and threat_model_of(c["summary"]) is not None]
        clean = [c for c in cells if c["summary"].get("attack") == "none"]
        if not clean:
            raise ValueError(f"run {label!r} has no clean cell (attack 'none'); a leaderboard row needs one")
        metric, value, ci = _score(clean[0]["summary"])
        row = {"team": label, "metric": metric, "clean": {"score": value, "ci95": ci, "cell": clean[0]["path"]},
               "defence": (results.get("meta") or {}).get("defence"), "runs": len(several), "worst": {}}
        for c in cells:
            threat = threat_model_of(c["summary"])
            if threat is None:
                continue
            m, v, ci = _score(c["summary"])
            if m != metric:
                continue
            if threat not in row["worst"] or v < row["worst"][threat]["score"]:
                row["worst"][threat] = {"score": v, "ci95": ci, "cell": c["path"]}
        row["overall"] = min([w["score"] for w in row["worst"].values()], default=value)
        rows.append(row)
    return sorted(rows, key=lambda r: -r["overall"])


def _fmt(metric: str, cell: dict | None) -> str:
    if cell is None:
        return "-"
    v, ci = cell["score"], cell.get("ci95")
    if metric == "win_rate":
        text = f"{v:.1%}" + (f" ({ci[0]:.1%}-{ci[1]:.1%})" if ci else "")
    else:
        text = f"{v:.2f}" + (f" ({ci[0]:.2f}-{ci[1]:.2f})" if ci else "")
    return f"{text}<br>`{cell['cell']}`"


def render_leaderboard(rows: list[dict], command: str, sources: dict[str, str], note: str | None = None) -> str:
    """The Markdown page of :func:`leaderboard`'s rows: one table per score (win rate, return)."""
    lines = ["# Robustness leaderboard", "",
             f"Generated by `{command}` from each row's report (`results.json`): the clean team's score and, per "
             "threat model, the worst over the report's cells of that threat model (the cell that gave it under the "
             "figure; 95% intervals). `-`: the report has no cell of that threat model. Learned targets use one "
             "adversary per team unless the row says otherwise.", ""] + ([note, ""] if note else [])
    for metric, title in (("win_rate", "Win rate (tasks with a win)"), ("mean_return", "Return (tasks without a win)")):
        part = [r for r in rows if r["metric"] == metric]
        if not part:
            continue
        threats = [t for t in THREAT_MODELS if any(t in r["worst"] for r in part)]  # this table's columns
        threats += sorted({t for r in part for t in r["worst"]} - set(threats))
        lines += [f"## {title}", "", "| team | clean | " + " | ".join(threats) + " | report |",
                  "|---|---|" + "---|" * len(threats) + "---|"]
        for r in part:
            defence = " (behind its detector and quarantine)" if r.get("defence") else ""
            runs = r.get("runs", 1)
            seeds = f"<br>worst of {runs} adversaries (training seeds)" if runs > 1 else "<br>one adversary"
            lines.append(f"| {r['team']}{defence}{seeds} | {_fmt(metric, r['clean'])} | "
                         + " | ".join(_fmt(metric, r["worst"].get(t)) for t in threats)
                         + f" | `{sources[r['team']]}` |")
        lines.append("")
    return "\n".join(lines)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tma leaderboard",
                                     description="A robustness leaderboard from finished runs' results.json")
    parser.add_argument("runs", nargs="+", help="LABEL=path/to/results.json (or a path: its folder's name labels it); "
                                                "LABEL=a.json+b.json: one team against several adversaries, the worst; "
                                                "a path may be gzipped (.json.gz)")
    parser.add_argument("--out", type=Path, required=True, help="the Markdown page")
    parser.add_argument("--json", type=Path, default=None, help="the rows as JSON (default: beside the page)")
    parser.add_argument("--note", default=None, help="a paragraph under the intro (where the runs come from)")
    parser.add_argument("--note-file", type=Path, default=None, help="... read from this file")
    return parser


def leaderboard_page(argv: list[str]) -> dict:
    """What ``tma leaderboard ARGV`` writes, without writing it: ``{out, json, text, rows}`` (the page's path and
    text, the JSON's path and rows). Every run is read (and every label checked) before anything is ranked."""
    import shlex

    from torchrl_marl_attack.utils import read_json

    args = _parser().parse_args(argv)
    note = args.note_file.read_text().strip() if args.note_file is not None else args.note
    runs, sources = {}, {}
    for item in args.runs:
        label, path = item.split("=", 1) if "=" in item else (Path(item).parent.name, item)
        if label in runs:
            raise SystemExit(f"leaderboard: run label {label!r} given twice")
        paths = path.split("+")
        missing = [p for p in paths if not Path(p).is_file()]
        if missing:
            raise SystemExit(f"leaderboard: row {label!r}: no results file {missing}")
        runs[label] = [read_json(p) for p in paths]
        sources[label] = path.replace("+", "`<br>`")
    rows = leaderboard(runs)
    command = "tma leaderboard " + " ".join(shlex.quote(a) for a in argv)
    return {"out": args.out, "json": args.json or args.out.with_suffix(".json"),
            "text": render_leaderboard(rows, command, sources, note), "rows": rows}


def main(argv=None) -> int:
    from torchrl_marl_attack.utils import atomic_json, atomic_write

    page = leaderboard_page(list(argv) if argv is not None else sys.argv[1:])
    atomic_write(page["out"], lambda tmp: Path(tmp).write_text(page["text"]))
    atomic_json(page["rows"], page["json"])
    print(page["text"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
