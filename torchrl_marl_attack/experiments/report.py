"""The report of a grid, declared as data (the grid's ``report:``) and rendered here.

A report declaration has ``title``, ``intro`` (lines), ``baseline`` (the clean cell that
reward reductions are measured against), ``tables``, ``claims`` and ``figures``
(:mod:`torchrl_marl_attack.experiments.figures`). Cells are found by *selectors*: a
section and the labels of its axes (``{section: jsma, theta: 0.9, target: owr}``); the
victim and seed are the grid's first unless given.

Tables (each ``title``, optional ``text``):

* rows x metric columns: ``rows`` is a list of ``{label, cell}``, ``{label, best:
  {section, ..., min|max: metric}}`` (the best cell of a sweep) or ``{each: {section,
  axis}, label}`` (one row per label of the axis, or of several axes, in grid order;
  ``{axis}`` in the label template is the cell's label), or ``{each: ..., order,
  labels, paper}`` (one row per axis label, in ``order``, named by ``labels``, with
  ``paper`` numbers); a row may carry ``paper: [numbers]`` and ``paper_key``. Columns
  are ``{header, metric, format}`` (a summary field or ``reduction``,
  ``victim_alive``, ``l1_changed``) or ``{header, paper: index, format}``.
* a matrix: ``columns: {each: {section, axis}, metric, format}`` (one column per label;
  each row's cell gets that label), the paper's numbers in ``paper: {paper_key:
  {label: value}}`` shown in parentheses.
* ``kind: victims``: one row per victim of the grid, columns ``{header, cell, metric, format}``.

A cell the grid has but did not run shows *not run* (the reasons are listed under the
table); a selector the grid does not have is an error (a MissingCellError naming it),
unless the table says ``optional: true``, when its row is left out and the table says so.

Claims: ``{claim, kind, ...}`` with kind ``at_most`` / ``at_least`` (``cell``,
``metric``, ``value``), ``below_all`` (every ``cells`` below every ``than``),
``reduction_within`` (``cell``'s reduction within ``value`` relative of ``of``'s),
``same_l1`` (``cell``'s reward at most the ``curve``'s at the same L1, interpolated),
``cheaper_stronger`` (a ``than`` cell of at most ``best``'s L1 with a lower reward),
``best_above`` (``best``'s ``metric`` above ``than``'s); ``why_not`` names an
explanation computed from the run (:data:`WHY_NOT`).
"""

from __future__ import annotations

import itertools
import json
from typing import Callable

from torchrl_marl_attack.experiments.run import GridResults, MissingCellError

__all__ = ["render_report", "render_table", "check_report", "write_report", "check_claims", "same_l1_comparison", "FORMATS", "CLAIMS", "WHY_NOT"]

NOT_RUN = "not run"


def _pct(x) -> str:
    return f"{100 * x:.1f}%"


def _ci(r: dict, key: str, pct: bool) -> str:
    lo, hi = r[f"{key}_ci95"]
    f = _pct if pct else (lambda v: f"{v:.2f}")
    return f"{f(r[key])} ({f(lo)}-{f(hi)})"


FORMATS: dict[str, Callable] = {
    "pct": lambda r, k: _pct(r[k]),
    "pct_ci": lambda r, k: _ci(r, k, True),
    "num": lambda r, k: f"{r[k]:.2f}",
    "num1": lambda r, k: f"{r[k]:.1f}",
    "num_ci": lambda r, k: _ci(r, k, False),
    "int": lambda r, k: f"{int(r[k])}",
}


class _Ctx:
    """The results, the primary victim and seed, and the baseline reward."""

    def __init__(self, results: GridResults, decl: dict, baseline: bool = True):
        self.results = results
        self.victim = results.grid.victims[0] if results.grid.victims else 0
        self.seed = results.grid.seeds[0] if results.grid.seeds else 0
        #: the text of a failed claim without an explanation of its own (the report's ``differences``)
        self.differences = decl.get("differences")
        base = decl.get("baseline") if baseline else None
        self.baseline, self.baseline_key = None, None
        if base:
            self.baseline_key, r = self.cell(base)
            self.baseline = None if r is None else r["mean_return"]

    def _norm(self, selector: dict) -> dict:
        sel = dict(selector)
        sel.setdefault("victim", self.victim)
        sel.setdefault("seed", self.seed)
        if "section" not in sel:
            raise ValueError(f"a cell selector needs a section: {selector!r}")
        return sel

    def cell(self, selector: dict):
        """(key, summary or None) of the one grid cell the selector names; MissingCellError otherwise."""
        sel = self._norm(selector)
        found = self.results.find(**sel)
        if len(found) != 1:
            raise MissingCellError(f"{len(found)} cells of the grid match {sel} (a report needs exactly one; "
                                   f"sections: {list(self.results.grid.sections)})")
        return found[0]

    def cells(self, selector: dict):
        """Every (key, summary) matching (summary None: not run); MissingCellError if none."""
        sel = self._norm(selector)
        found = self.results.find(**sel)
        if not found:
            raise MissingCellError(f"no cell of the grid matches {sel}; sections: {list(self.results.grid.sections)}")
        return found

    def best(self, spec: dict):
        """The (key, summary) of the run cells matching ``spec`` with the lowest (``min``) or highest ``max`` metric."""
        spec = dict(spec)
        lowest, highest = spec.pop("min", None), spec.pop("max", None)
        metric = lowest or highest
        if metric is None:
            raise ValueError(f"best needs min: <metric> or max: <metric>, got {spec!r}")
        run = [(k, r) for k, r in self.cells(spec) if r is not None]
        if not run:
            return self.cells(spec)[0][0], None
        pick = min if lowest else max
        return pick(run, key=lambda kr: kr[1][metric])


def _metric(ctx: _Ctx, r: dict, metric: str, fmt: str | None) -> str:
    """One table entry of summary ``r``: a summary field in a format, or a derived value."""
    if metric == "reduction":
        return "-" if ctx.baseline is None else f"{ctx.baseline - r['mean_return']:.2f}"
    if metric == "victim_alive":
        alive, in_wins = r.get("survival_rate"), r.get("survival_rate_in_wins")
        v = int(r.get("victim", ctx.victim))
        if alive is None:
            return "-"
        return f"{_pct(alive[v])} / {'-' if in_wins is None else _pct(in_wins[v])}"
    if metric == "l1_changed":
        if "mean_l1_changed" not in r:
            return "-"
        return f"{r['mean_l1_changed']:.2f} ({_pct(r['changed_rate'])})"
    if metric not in r or r[metric] is None:
        return "-"
    fmt = fmt or "num"
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; choose one of {list(FORMATS)}")
    return FORMATS[fmt](r, metric)


def _expand_rows(ctx: _Ctx, rows, lookup: bool = True) -> list[dict]:
    """Row declarations -> [{label, key, summary, paper, paper_key, selector}] (``each`` expanded; without
    ``lookup``, a matrix's rows, only the selectors: the columns complete them)."""
    if isinstance(rows, dict):
        rows = [rows]
    out = []
    for row in rows:
        if "each" in row:
            each = dict(row["each"])
            section, axes = each["section"], each["axis"]
            axes = [axes] if isinstance(axes, str) else list(axes)
            grid = ctx.results.grid
            label_lists = [grid.labels(section, a) for a in axes]
            if "order" in row:
                order = [str(x) for x in row["order"]]
                missing = [x for x in order if x not in label_lists[0]]
                if missing:
                    raise MissingCellError(f"row order names {missing}, not labels of {section}.{axes[0]} "
                                           f"({label_lists[0]})")
                label_lists[0] = order
            for combo in itertools.product(*label_lists):
                labels = dict(zip(axes, combo))
                name = (row.get("labels") or {}).get(combo[0]) if len(axes) == 1 and "labels" in row else None
                template = row.get("label", "{" + "}+{".join(axes) + "}")
                # an axis value of None (e.g. no budget cap) reads "none" in a row's label
                label = name or template.format(**{a: "none" if v == "None" else v for a, v in labels.items()})
                key, summary = ctx.cell({"section": section, **labels}) if lookup else (None, None)
                paper = (row.get("paper") or {}).get(combo[0]) if isinstance(row.get("paper"), dict) else None
                out.append({"label": label, "key": key, "summary": summary, "paper": paper,
                            "paper_key": row.get("paper_key", "").format(**labels) or None,
                            "selector": {"section": section, **labels}})
        elif "best" in row:
            key, summary = ctx.best(row["best"])
            labels = dict(key.labels)
            out.append({"label": row.get("label", str(key)).format(**labels), "key": key, "summary": summary,
                        "paper": row.get("paper"), "paper_key": row.get("paper_key"), "selector": None})
        else:
            key, summary = ctx.cell(row["cell"]) if lookup else (None, None)
            out.append({"label": row["label"], "key": key, "summary": summary, "paper": row.get("paper"),
                        "paper_key": row.get("paper_key"), "selector": dict(row["cell"])})
    return out


def _paper(value, fmt) -> str:
    if value is None:
        return "-"
    return _pct(value) if fmt in ("pct", "pct_ci") else f"{value:.2f}"


def render_table(table: dict, results: GridResults, ctx: _Ctx | None = None) -> list[str]:
    """The Markdown lines of one declared table (see the module docstring)."""
    ctx = ctx or _Ctx(results, {})
    lines = [f"## {table['title']}", ""]
    if table.get("text"):
        lines += [str(table["text"]), ""]
    left_out, not_run = [], {}
    if table.get("kind") == "victims":
        columns = table["columns"]
        if table.get("optional"):  # the columns this grid has cells for
            kept = [c for c in columns if results.grid.select(**{**c["cell"], "seed": ctx.seed})]
            left_out += [c["header"] for c in columns if c not in kept]
            columns = kept
        lines += ["| victim | " + " | ".join(c["header"] for c in columns) + " |", "|---" * (len(columns) + 1) + "|"]
        for v in results.grid.victims:
            entries = []
            for col in columns:
                key, r = ctx.cell({**col["cell"], "victim": v})
                if r is None:
                    not_run[key] = results.not_run.get(key, "")
                entries.append(NOT_RUN if r is None else _metric(ctx, r, col["metric"], col.get("format")))
            lines.append(f"| {v} | " + " | ".join(entries) + " |")
    else:
        rows, columns = [], table["columns"]
        for decl in (table["rows"] if isinstance(table["rows"], list) else [table["rows"]]):
            try:
                rows += _expand_rows(ctx, [decl], lookup=not isinstance(columns, dict))
            except MissingCellError as e:
                if not table.get("optional"):
                    raise MissingCellError(f"table {table['title']!r}: {e}") from None
                left_out.append(decl.get("label", str(decl)))
        if isinstance(columns, dict):  # a matrix: one column per label of an axis
            each = columns["each"]
            col_labels = results.grid.labels(each["section"], each["axis"])
            case = (lambda s: s.upper()) if columns.get("label_case") == "upper" else (lambda s: s)
            paper = table.get("paper") or {}
            lines += ["| row | " + " | ".join(case(c) for c in col_labels) + " |", "|---" * (len(col_labels) + 1) + "|"]
            for row in rows:
                entries = []
                for c in col_labels:
                    key, r = ctx.cell({**row["selector"], each["axis"]: c})
                    p = (paper.get(row["paper_key"]) or {}).get(c) if row["paper_key"] else None
                    if r is None:
                        not_run[key] = results.not_run.get(key, "")
                        entries.append(NOT_RUN)
                        continue
                    value = _metric(ctx, r, columns["metric"], columns.get("format"))
                    entries.append(value + ("" if not paper else f" ({_paper(p, columns.get('format'))})"))
                lines.append(f"| {row['label']} | " + " | ".join(entries) + " |")
        else:
            lines += ["| row | " + " | ".join(c["header"] for c in columns) + " |", "|---" * (len(columns) + 1) + "|"]
            for row in rows:
                entries = []
                for col in columns:
                    if "paper" in col:
                        values = row["paper"] or []
                        entries.append(_paper(values[col["paper"]] if col["paper"] < len(values) else None,
                                              col.get("format")))
                    elif row["summary"] is None:
                        not_run[row["key"]] = results.not_run.get(row["key"], "")
                        entries.append(NOT_RUN)
                    else:
                        entries.append(_metric(ctx, row["summary"], col["metric"], col.get("format")))
                lines.append(f"| {row['label']} | " + " | ".join(entries) + " |")
    if left_out:
        lines += ["", "Left out (not in this grid): " + "; ".join(left_out) + "."]
    if not_run:
        lines += ["", "Not run:"] + [f"- `{k}`: {why}" for k, why in not_run.items()]
    return lines + [""]


# ----------------------------------------------------------------------------- claims
def same_l1_comparison(cell: dict, curve: list[dict]) -> tuple[bool, str]:
    """Is ``cell``'s reward at most that of the ``curve`` (fixed-theta cells) at ``cell``'s L1?

    The curve's reward at that L1 is interpolated linearly between its cells sorted by L1.
    Below the curve's smallest L1, the cell must beat the cheapest curve cell (it is then
    cheaper and stronger); above its largest L1 the comparison is undecided (False).

        >>> same_l1_comparison({"mean_l1": 5.0, "mean_return": 9.0},
        ...                    [{"mean_l1": 4.0, "mean_return": 12.0}, {"mean_l1": 6.0, "mean_return": 8.0}])
        (True, 'JSMA 10.00 at that L1 (interpolated between L1 4.00 and 6.00)')
    """
    points = sorted((c["mean_l1"], c["mean_return"]) for c in curve)
    l1, reward = cell["mean_l1"], cell["mean_return"]
    if l1 <= points[0][0]:
        return reward <= points[0][1], f"JSMA {points[0][1]:.2f} at L1 {points[0][0]:.2f} (more L1)"
    if l1 > points[-1][0]:
        return False, f"beyond every fixed theta (largest L1 {points[-1][0]:.2f}): add a larger theta"
    for (x0, y0), (x1, y1) in zip(points, points[1:]):
        if x0 <= l1 <= x1:
            at = y0 if x1 == x0 else y0 + (y1 - y0) * (l1 - x0) / (x1 - x0)
            return reward <= at, f"JSMA {at:.2f} at that L1 (interpolated between L1 {x0:.2f} and {x1:.2f})"
    raise AssertionError("unreachable")


def _run(ctx, selector):
    key, r = ctx.cell(selector)
    if r is None:
        raise _NotRun(key)
    return r


class _NotRun(Exception):
    pass


def _at(op):
    def check(ctx, c):
        r = _run(ctx, c["cell"])
        value = r[c["metric"]]
        holds = value <= c["value"] if op == "at_most" else value >= c["value"]
        shown = _pct(value) if c["metric"].endswith("rate") else f"{value:.2f}"
        return holds, shown
    return check


def _below_all(ctx, c):
    m = c["metric"]
    ours = [_run(ctx, s)[m] for s in c["cells"]]
    theirs = [_run(ctx, s)[m] for s in c["than"]]
    return max(ours) < min(theirs), (f"{', '.join(f'{s.get(k)}' for s in c['cells'] for k in s if k != 'section')}: "
                                     f"{', '.join(f'{v:.2f}' for v in ours)}; best of the others {min(theirs):.2f}")


def _reduction_within(ctx, c):
    if ctx.baseline_key is None:
        raise ValueError("claim kind reduction_within needs the report's baseline cell (report.baseline)")
    if ctx.baseline is None:
        raise _NotRun(ctx.baseline_key)
    a = ctx.baseline - _run(ctx, c["cell"])["mean_return"]
    b = ctx.baseline - _run(ctx, c["of"])["mean_return"]
    return abs(a - b) <= c["value"] * abs(b), f"{a:.2f} vs {b:.2f}"


def _same_l1(ctx, c):
    r = _run(ctx, c["cell"])
    curve = [s for _, s in ctx.cells(c["curve"]) if s is not None]
    holds, at = same_l1_comparison(r, curve)
    return holds, f"d-JSMA reward {r['mean_return']:.2f} at L1 {r['mean_l1']:.2f}; {at}"


def _cheaper_stronger(ctx, c):
    key, it = ctx.best(c["best"])
    if it is None:
        raise _NotRun(key)
    others = [s for sel in c["than"] for _, s in ctx.cells(sel) if s is not None and s["mean_l1"] <= it["mean_l1"]]
    best = min(others, key=lambda r: r["mean_return"], default=None)
    holds = best is not None and best["mean_return"] < it["mean_return"]
    return holds, (f"it-FGSM reward {it['mean_return']:.2f} at L1 {it['mean_l1']:.2f}"
                   + ("" if best is None else f"; JSMA {best['mean_return']:.2f} at L1 {best['mean_l1']:.2f}"))


def _best_above(ctx, c):
    key, b = ctx.best(c["best"])
    if b is None:
        raise _NotRun(key)
    other = _run(ctx, c["than"])
    m = c["metric"]
    return b[m] > other[m], f"best {key.section} {b[m]:.2f} vs {other[m]:.2f}"


CLAIMS: dict[str, Callable] = {"at_most": _at("at_most"), "at_least": _at("at_least"), "below_all": _below_all,
                               "reduction_within": _reduction_within, "same_l1": _same_l1,
                               "cheaper_stronger": _cheaper_stronger, "best_above": _best_above}


def _why_margin(ctx, why: dict, c) -> str:
    """The battle's margin: the team wins without the victim. ``why``: ``{kind: margin, absent: <the cell with the
    victim absent>, reference: <what the paper's setting gives there, as text>}``."""
    if why.get("absent") is None:  # a declaration of 0.5 (why_not: margin) names no cell: no figure to give
        return ctx.differences or "the battle's margin: the team can win without the victim"
    try:
        absent = _run(ctx, why["absent"])
    except (MissingCellError, _NotRun):
        return ctx.differences
    others = f"{len(absent['survival_rate']) - 1} others" if absent.get("survival_rate") else "others"
    reference = f" ({why['reference']})" if why.get("reference") else ""
    text = (f"the team wins {_pct(absent['win_rate'])} with the victim absent from the start{reference}: an "
            f"adversary has to make the {others} lose too, not only take the victim out of the fight")
    r = _run(ctx, c["cell"])
    in_wins = r.get("survival_rate_in_wins")
    if in_wins:
        text += f"; in {_pct(in_wins[ctx.victim])} of the team's wins here the victim was alive at the end"
    return text


def _why_weak_random(ctx, why: dict, c) -> str:
    """Random is a weak baseline in our battle; where FGSM is weaker and where stronger. ``why``: ``{kind:
    weak_random, reference: <the paper's figure for it, as text>}``; the claim's ``than`` is the Random cell."""
    rnd = _run(ctx, c["than"])
    section = c["best"]["section"]
    cells = [(k, s) for k, s in ctx.cells({"section": section}) if s is not None]
    weaker = [k.label("epsilon") for k, s in cells if s["mean_return"] > rnd["mean_return"]]
    stronger = [(k, s) for k, s in cells if s["mean_return"] <= rnd["mean_return"]]
    reference = f"; {why['reference']}" if why.get("reference") else ""
    text = f"Random is a weak baseline here (the team still wins {_pct(rnd['win_rate'])} with a Random victim{reference})"
    if stronger:
        first = min(stronger, key=lambda ks: float(ks[0].label("epsilon") or 0))
        text += (f"; FGSM is weaker than it at epsilon {', '.join(weaker) or '-'} and stronger at "
                 f"{', '.join(k.label('epsilon') for k, _ in stronger)} (L1 {first[1]['mean_l1']:.1f} and more: "
                 f"most of the victim's view moved)")
    return text


#: the explanations a claim may declare (``why_not: {kind: <name>, ...}`` in the grid's report): each computes
#: its figures from the run's cells; the paper's own figures and words come from the declaration
WHY_NOT: dict[str, Callable] = {"margin": _why_margin, "weak_random": _why_weak_random}


def _why_not(ctx, c) -> str | None:
    why = c.get("why_not")
    if why is None:
        return ctx.differences
    if isinstance(why, str):
        why = {"kind": why}
    if not isinstance(why, dict) or why.get("kind") not in WHY_NOT:
        raise ValueError(f"claim {c.get('claim')!r}: why_not must be {{kind: <one of {list(WHY_NOT)}>, ...}}, got "
                         f"{why!r}")
    try:
        return WHY_NOT[why["kind"]](ctx, why, c)
    except KeyError as e:
        raise ValueError(f"claim {c.get('claim')!r}: why_not {why['kind']!r} needs {e.args[0]!r}") from None


def check_claims(claims: list[dict], results: GridResults, ctx: _Ctx | None = None) -> list[dict]:
    """Each declared claim checked: ``{claim, holds (True/False/None: not run), measured, why_not}``."""
    ctx = ctx or _Ctx(results, {})
    out = []
    for c in claims:
        kind = c.get("kind")
        if kind not in CLAIMS:
            raise ValueError(f"claim {c.get('claim')!r}: unknown kind {kind!r}; choose one of {list(CLAIMS)}")
        try:
            holds, measured = CLAIMS[kind](ctx, c)
        except _NotRun as e:
            out.append({"claim": c["claim"], "holds": None, "measured": f"{NOT_RUN} ({e.args[0]})", "why_not": None})
            continue
        out.append({"claim": c["claim"], "holds": bool(holds), "measured": measured,
                    "why_not": None if holds else _why_not(ctx, c)})
    return out


def _in_grid(decl, results: GridResults) -> bool:
    """Whether every section a table, claim or figure declaration names is in the grid."""
    if isinstance(decl, dict):
        if isinstance(decl.get("section"), str) and decl["section"] not in results.grid.sections:
            return False
        return all(_in_grid(v, results) for v in decl.values())
    if isinstance(decl, list):
        return all(_in_grid(v, results) for v in decl)
    return True


def render_report(results: GridResults, decl: dict, header: list[str] | None = None,
                  figure_lines: list[str] | None = None, partial: bool = False,
                  timing: bool = True) -> tuple[str, dict]:
    """The Markdown report of ``results`` by declaration ``decl`` and the derived data for ``results.json``.

    ``partial``: the grid is a subset of the declared one (some sections left out on purpose): the
    rows, tables and claims that name a missing section are left out, and the report lists them.
    """
    ctx = _Ctx(results, decl, baseline=_in_grid(decl.get("baseline"), results))
    lines = [f"# {decl.get('title', 'Robustness report')}", ""] + list(header or [])
    lines += [str(x) for x in decl.get("intro", [])] + [""]
    skipped = []
    for table in decl.get("tables", []):
        if partial and not _in_grid(table, results):
            rows = table.get("rows")  # a table of rows keeps the rows of the sections this run has
            kept = [r for r in rows or [] if _in_grid(r, results)]
            if kept and _in_grid({k: v for k, v in table.items() if k != "rows"}, results):
                lines += render_table({**table, "rows": kept}, results, ctx)
                skipped.append(f"{len(rows) - len(kept)} row(s) of \"{table['title']}\"")
                continue
            skipped.append(table["title"])
            continue
        lines += render_table(table, results, ctx)
    if figure_lines:
        lines += ["## Figures", ""] + figure_lines
    claims = decl.get("claims", [])
    if partial:
        needs = lambda c: {k: v for k, v in c.items() if k != "why_not"}  # noqa: E731 (an explanation may go)
        skipped += [c["claim"] for c in claims if not _in_grid(needs(c), results)]
        claims = [c for c in claims if _in_grid(needs(c), results)]
    if skipped:
        lines += ["Left out with the sections this run did not include: " + "; ".join(skipped) + ".", ""]
    checks = check_claims(claims, results, ctx)
    if checks:
        lines += ["## The paper's shape, checked", "", "| claim | holds | measured | why not (from this run) |",
                  "|---|---|---|---|"]
        shown = {True: "yes", False: "no", None: NOT_RUN}
        lines += [f"| {c['claim']} | {shown[c['holds']]} | {c['measured']} | {c['why_not'] or ''} |" for c in checks]
        lines += [""] + ([str(decl["claims_note"]), ""] if decl.get("claims_note") else [])
    lines += timing_lines(results) if timing else []
    if results.not_run:
        lines += ["## Cells not run", ""] + [f"- `{k}`: {why}" for k, why in results.not_run.items()] + [""]
    return "\n".join(lines), {"checks": checks, "baseline_reward": ctx.baseline}


# ----------------------------------------------------------------------------- writing it
def shown_path(path: str) -> str:
    """A checkpoint as a reader can pass it again: ``pretrained:NAME`` if shipped, else relative to here."""
    from pathlib import Path

    import torchrl_marl_attack as tma

    p = Path(path).resolve()
    if p.parent == Path(tma.__file__).resolve().parent / "checkpoints":
        return f"pretrained:{p.stem}"
    try:
        return str(p.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def selection_note(path: str) -> str:
    """How a checkpoint was chosen, from the selection its metadata records."""
    from torchrl_marl_attack.pretrained import read_checkpoint_metadata

    sel = read_checkpoint_metadata(path).get("selection")
    if not sel:
        return f"`{shown_path(path)}` (no selection recorded)"
    chosen = next(c for c in sel["candidates"] if c["candidate"] == sel["chosen"])
    score = (f"its team win rate there {_pct(chosen['win_rate'])}" if chosen.get("win_rate") is not None
             else f"its team mean return there {chosen['mean_return']:.2f}")  # a task without a win
    return (f"`{shown_path(path)}`: chosen among {len(sel['candidates'])} candidate(s) on {chosen['episodes']} episodes "
            f"of seed {sel['seed']} of the {sel['stream']!r} stream ({sel['criterion']}; {score})")


def versions() -> str:
    """The versions a report was made with."""
    import platform

    import tensordict
    import torch
    import torchrl
    import vmas

    import torchrl_marl_attack as tma

    return (f"torchrl_marl_attack {tma.__version__}, torch {torch.__version__}, torchrl {torchrl.__version__}, "
            f"tensordict {tensordict.__version__}, vmas {vmas.__version__}, python {platform.python_version()}")


def timing_lines(results: GridResults) -> list[str]:
    """Where the battle time went: each kind of cell (threat model, crafter) with its cells, battles and
    seconds (the cells' own ``wall_s``, from whichever run computed them), largest first."""
    kinds: dict[tuple, list] = {}
    seen = set()
    cells = {c.key: c for c in results.grid.cells}
    for key, r in results.summaries.items():
        cell = cells[key]
        sig = (json.dumps(cell.spec.to_dict(), sort_keys=True), cell.adversary, cell.episodes)
        if sig in seen:  # one computation under two names counts once
            continue
        seen.add(sig)
        k = kinds.setdefault((r.get("attack"), r.get("crafter")), [0, 0, 0.0])
        k[0], k[1], k[2] = k[0] + 1, k[1] + int(r.get("episodes", 0)), k[2] + float(r.get("wall_s", 0.0))
    if not kinds:
        return []
    total = sum(v[2] for v in kinds.values()) or 1.0
    lines = ["## Time by kind of cell", "", "The battles' own wall time of each cell (as recorded when it ran; a "
             "reused cell keeps the time of the run that computed it), by threat model and crafter.", "",
             "| threat | crafter | cells | battles | seconds | ms per battle | share |", "|---|---|---|---|---|---|---|"]
    for (threat, crafter), (cells, battles, secs) in sorted(kinds.items(), key=lambda kv: -kv[1][2]):
        lines.append(f"| {threat} | {crafter or '-'} | {cells} | {battles} | {secs:.0f} | "
                     f"{1000 * secs / max(battles, 1):.1f} | {_pct(secs / total)} |")
    return lines + [""]


def check_report(grid, decl: dict, partial: bool = False) -> None:
    """Renders ``decl`` against ``grid`` with no cell run: a selector that names no cell of the grid, an
    unknown claim kind or format is refused here, before any battle."""
    empty = GridResults(grid, {}, {c.key: "" for c in grid.cells})
    render_report(empty, decl, partial=partial)
    from torchrl_marl_attack.experiments.figures import FIGURES

    for f in decl.get("figures", []):
        if f.get("kind") not in FIGURES:
            raise ValueError(f"unknown figure kind {f.get('kind')!r}; choose one of {list(FIGURES)}")


def write_report(results: GridResults, decl: dict, output_dir, *, command: str, stream: str = "report",
                 device="cpu", threads: int | None = None, wall_s: float | None = None, config: dict | None = None,
                 figures: bool = True, partial: bool = False) -> dict:
    """Figures, ``REPORT.md`` and ``results.json`` of a finished grid in ``output_dir``, atomically; returns the latter.

    The header says the command, the seed stream and seeds, the team and adversaries and how each
    was chosen (their selection metadata), the versions; ``results.json`` holds every cell's key and
    summary, the cells not run and why, the claims checked and the report declaration itself.
    """
    import platform
    import time
    from pathlib import Path

    from torchrl_marl_attack.experiments.figures import draw_figures
    from torchrl_marl_attack.pretrained import env_for_team
    from torchrl_marl_attack.seeding import seed_record
    from torchrl_marl_attack.teams.resolve import team_source
    from torchrl_marl_attack.utils import atomic_json, atomic_write

    start = time.perf_counter()
    out = Path(output_dir)
    source = results.team_source or team_source(results.team)
    team_meta = source.metadata
    seeds = [seed_record(stream, s) for s in results.grid.seeds]
    figure_lines = []
    figure_decls = [f for f in decl.get("figures", []) if not partial or _in_grid(f, results)]
    if figures and figure_decls:
        env = env_for_team(team_meta, num_envs=4, seed=results.grid.seeds[0])
        team = source.load(env=env)
        figure_lines = draw_figures(results, figure_decls, out, team=team, env=env, stream=stream)
    wall = (wall_s or 0.0) + time.perf_counter() - start
    adversaries = sorted({(label, v, p) for (label, v), p in results.adversaries.items() if p is not None},
                         key=lambda t: (t[0], str(t[1]), t[2]))  # v: a victim, or "0+1" for a joint adversary
    header = [
        f"Command: `{command}` - seed(s) {', '.join(str(s['seed']) for s in seeds)} of the {stream!r} stream "
        f"(battle generator seed(s) {', '.join(str(s['battle_seed']) for s in seeds)}; training, in-run evaluation "
        f"and checkpoint selection use other streams), victim(s) {', '.join(map(str, results.grid.victims))} "
        f"(tables: agent {results.grid.victims[0]}), device {device}, {threads} threads; wall time {wall / 60:.1f} min "
        f"({results.cells_run} cells run now, {results.cells_reused} reused from an earlier run).", "",
        f"Team: `{shown_path(results.team)}`; adversaries: "
        + (", ".join(f"{label.upper()} (victim {v}) `{shown_path(p)}`" for label, v, p in adversaries) or "none") + "."
        + ("" if results.defence is None else
           f" Defence at execution: detector `{results.defence['detector']}`"
           + (", a flagged agent quarantined (observation attacks; against direct control the detector only "
              "watches)" if results.defence["quarantine"] else ", watching only") + "."),
        "How each was chosen (`recipes/select_checkpoint.py`, recorded in its metadata): "
        + "; ".join([selection_note(results.team) if source.form == "checkpoint" else
                     f"`{results.team}`: a team given by its user (no selection recorded)"] + [f"{label.upper()} (victim {v}) " + selection_note(p)
                                                      for label, v, p in adversaries]) + ".", "",
        f"Versions: {versions()}.", ""]
    text, derived = render_report(results, decl, header, figure_lines, partial=partial)
    result = {"meta": {"command": command, "team": results.team, "stream": stream, "seeds": seeds,
                       "adversaries": [{"label": label, "victim": v, "checkpoint": p} for label, v, p in adversaries],
                       "defence": results.defence, "cells_run": results.cells_run, "cells_reused": results.cells_reused, "wall_s": wall,
                       "versions": versions(), "platform": platform.platform()},
              "config": config, **results.to_dict(), "derived": derived, "report": decl}
    atomic_json(result, out / "results.json")
    atomic_write(out / "REPORT.md", lambda tmp: Path(tmp).write_text(text))
    return result
