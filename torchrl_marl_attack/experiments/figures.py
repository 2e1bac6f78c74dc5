"""The figures of a report, declared in the grid's ``report.figures`` and drawn here (matplotlib, PNG/GIF).

Each declaration is ``{kind, file, ...}`` with kind one of :data:`FIGURES`:

* ``theta_curves``: target-action success and team reward against JSMA's theta
  (``curve: {section, axis}``), one line per label of ``by``, d-JSMA (``line``) dashed;
* ``epsilon_sweep``: win, misclassification, reward and target success against epsilon,
  one line per ``series`` (``{label, section, by}``);
* ``l1_ecdf``: small multiples, one panel per label of ``panels.by``: the empirical CDF
  of the L1 perturbation per attacked step of each ``curves`` entry (read from the cells'
  L1 histograms), the paper's mean L1 of d-JSMA+OWR marked: the share of steps under a
  budget reads straight off it;
* ``budget_curve``: win rate, target success and reward against a measured cost ``x`` (a
  summary field, e.g. ``mean_queries`` or ``mean_l1``), one line per ``series`` (``{label,
  section, <axis>: label}``), for the cells of a budget axis;
* ``gradient_heatmap``: dQ/dx of the victim at one step of a clean battle;
* ``battle_gifs``: one battle clean and under ``cell``'s attack (``enabled`` false skips it).

Every file is written atomically; :func:`draw_figures` returns the report's Markdown lines.
"""

from __future__ import annotations

from pathlib import Path

import torch

from torchrl_marl_attack.utils import atomic_write

__all__ = ["draw_figures", "FIGURES", "l1_ecdf"]

PAPER_DJSMA_OWR_L1 = 8.33  # the paper's Table 3 mean L1 of d-JSMA+OWR


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight"))
    _plt().close(fig)


def _run_cells(results, selector: dict) -> list[tuple]:
    victim, seed = results.grid.victims[0], results.grid.seeds[0]
    sel = {"victim": victim, "seed": seed, **selector}
    return [(k, s) for k, s in results.find(**sel) if s is not None]


def _theta_curves(results, fig_decl, path, **_):
    plt = _plt()
    curve, line, by = fig_decl["curve"], fig_decl.get("line"), fig_decl["by"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for label in results.grid.labels(curve["section"], by):
        cells = sorted(((float(k.label(curve["axis"])), s) for k, s in
                        _run_cells(results, {"section": curve["section"], by: label})), key=lambda ts: ts[0])
        if not cells:
            continue
        for ax, key in zip(axes, ("target_success_rate", "mean_return")):
            drawn, = ax.plot([t for t, _ in cells], [s[key] for _, s in cells], "o-", label=f"JSMA+{label.upper()}")
            dj = _run_cells(results, {**line, by: label}) if line else []
            if dj:
                ax.axhline(dj[0][1][key], ls="--", color=drawn.get_color(), label=f"d-JSMA+{label.upper()}")
    axes[0].set(xlabel="theta", ylabel="target-action success rate", title="JSMA: target-action success")
    axes[1].set(xlabel="theta", ylabel="mean team reward", title="JSMA: team reward")
    axes[1].legend(fontsize=7)
    _save(fig, path)
    return "JSMA against theta"


def _epsilon_sweep(results, fig_decl, path, **_):
    plt = _plt()
    panels = [("win_rate", "team win rate"), ("misclassification_rate", "misclassification"),
              ("mean_return", "total team reward"), ("target_success_rate", "target-action success")]
    if any("win_rate" not in s for s in results.summaries.values()):  # a task without a win: returns only
        panels = panels[1:]
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3.4))
    for series in fig_decl["series"]:
        by = series.get("by")
        groups = results.grid.labels(series["section"], by) if by else [None]
        for g in groups:
            sel = {"section": series["section"], **({by: g} if by else {})}
            cells = sorted(((float(k.label("epsilon")), s) for k, s in _run_cells(results, sel)), key=lambda es: es[0])
            if not cells:
                continue
            name = series["label"].format(**({by: g.upper()} if by else {}))
            for ax, (key, _) in zip(axes, panels):
                ax.plot([e for e, _ in cells], [s[key] for _, s in cells], "o-", label=name)
    for ax, (_, title) in zip(axes, panels):
        ax.set(xlabel="epsilon", title=title)
    axes[0].legend(fontsize=7)
    _save(fig, path)
    return "FGSM family against epsilon"


def _budget_curve(results, fig_decl, path, **_):
    """Win rate (where the task has one), target success and return against a measured cost ``x``."""
    plt = _plt()
    x_key = fig_decl["x"]
    panels = [("win_rate", "team win rate"), ("target_success_rate", "target-action success"),
              ("mean_return", "total team reward")]
    if any("win_rate" not in s for s in results.summaries.values()):
        panels = panels[1:]
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3.4))
    for series in fig_decl["series"]:
        sel = {k: v for k, v in series.items() if k != "label"}
        cells = sorted(((s[x_key], s) for _, s in _run_cells(results, sel) if s.get(x_key) is not None),
                       key=lambda xs: xs[0])
        if not cells:
            continue
        for ax, (key, _) in zip(axes, panels):
            ax.plot([x for x, _ in cells], [s[key] for _, s in cells], "o-" if len(cells) > 1 else "s",
                    label=series["label"])
    for ax, (_, title) in zip(axes, panels):
        ax.set(xlabel=fig_decl.get("xlabel", x_key), title=title)
        if fig_decl.get("log_x"):
            ax.set_xscale("log")
    axes[0].legend(fontsize=7)
    _save(fig, path)
    return fig_decl.get("caption", f"against {fig_decl.get('xlabel', x_key)}")


def l1_ecdf(summary: dict) -> tuple[torch.Tensor, torch.Tensor] | None:
    """(L1 values, share of attacked steps at most that L1) from a cell's L1 histogram; None without one.

    The histogram's bins (``l1_histogram``: edges, counts, and ``above`` the last edge) give
    the ECDF at each bin's upper edge; steps above the last edge keep it below 1.

        >>> x, y = l1_ecdf({"l1_histogram": {"edges": [0, 1, 2], "counts": [3, 1], "above": 1}})
        >>> x.tolist(), y.tolist()
        ([0.0, 1.0, 2.0], [0.0, 0.6, 0.8])
    """
    h = summary.get("l1_histogram")
    if not h:
        return None
    counts = torch.tensor(h["counts"], dtype=torch.float64)
    total = counts.sum() + h["above"]
    if total == 0:
        return None
    edges = torch.tensor(h["edges"], dtype=torch.float64)
    cdf = torch.cat([torch.zeros(1, dtype=torch.float64), counts.cumsum(0) / total])
    return edges, cdf


def _l1_ecdf(results, fig_decl, path, **_):
    plt = _plt()
    panels = fig_decl["panels"]
    labels = results.grid.labels(panels["section"], panels["by"])
    cols = min(3, len(labels))
    rows = -(-len(labels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.3 * rows), squeeze=False, sharex=True, sharey=True)
    for ax, label in zip(axes.flat, labels):
        for curve in fig_decl["curves"]:
            by = curve.get("by")
            groups = results.grid.labels(curve["section"], by) if by else [None]
            for g in groups:
                sel = {"section": curve["section"], panels["by"]: label, **({by: g} if by else {})}
                for _, s in _run_cells(results, sel):
                    e = l1_ecdf(s)
                    if e is not None:
                        ax.step(e[0].numpy(), e[1].numpy(), where="post", label=curve["label"].format(
                            **({by: g} if by else {})), lw=1.6 if by is None else 1.0, ls="-" if by is None else "--")
        ax.axvline(PAPER_DJSMA_OWR_L1, color="grey", lw=0.8, ls=":")
        ax.set(title=f"target {label.upper()}", xlim=(0, 40), ylim=(0, 1.01))
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(labels):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("L1 per attacked step")
    for ax in axes[:, 0]:
        ax.set_ylabel("share of attacked steps <= L1")
    axes.flat[0].legend(fontsize=7, loc="lower right")
    fig.suptitle(f"L1 perturbation per attacked step (ECDF); dotted: the paper's mean L1 of d-JSMA+OWR "
                 f"({PAPER_DJSMA_OWR_L1})", fontsize=9, y=1.03)
    _save(fig, path)
    return "L1 per attacked step, one panel per target (ECDF)"


def _gradient_heatmap(results, fig_decl, path, team=None, env=None, steps=8, **_):
    """dQ/dx of the victim (features by actions) at one step of a real clean battle."""
    from torchrl.envs.utils import step_mdp

    from torchrl_marl_attack.attacks.crafters import jacobian
    victim = results.grid.victims[0]
    tenv = team.wrap_env(env)
    policy = team.policy()
    td = tenv.reset()
    with torch.no_grad():
        for _ in range(steps):
            td = step_mdp(tenv.step(policy(td)))
    q_fn = team.q_function(td, victim)
    _, jac = jacobian(q_fn, td["agents", "observation"][:1, victim], torch.zeros(1, dtype=torch.long))
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 9))
    lim = jac[0].abs().max().item()
    im = ax.imshow(jac[0].T.numpy(), aspect="auto", cmap="RdBu_r", vmin=-lim, vmax=lim)
    names = env.layout.names
    ticks = [i for i, n in enumerate(names) if i == 0 or n.split("/")[0] != names[i - 1].split("/")[0]]
    ax.set_yticks(ticks, [names[i].split("/")[0] for i in ticks], fontsize=7)
    ax.set(xlabel="action", ylabel="observation feature", title=f"dQ/dx of the victim (agent {victim}), step {steps}")
    fig.colorbar(im, ax=ax, fraction=0.05)
    _save(fig, path)
    return "dQ/dx of the victim"


def first_won_battle(team, map_name: str, seed: int, stream: str, candidates: int = 16) -> int:
    """Index of the first of ``candidates`` seeded battles that the clean team wins (0 if none)."""
    import torchrl_marl_attack as tma
    from torchrl_marl_attack.evaluation import evaluate
    from torchrl_marl_attack.pretrained import trained_enemy_ai

    env = tma.make_env(map_name, num_envs=candidates, seed=seed, stream=stream, enemy_ai=trained_enemy_ai(team.metadata))
    won = evaluate(team.wrap_env(env), team.policy()).won
    return int(won.nonzero()[0, 0]) if won.any() else 0


def battle_gif(team, map_name: str, victim: int, spec, path, seed: int, stream: str, index: int = 0,
               candidates: int = 16, adversary=None) -> bool:
    """Films battle ``index`` of ``candidates`` seeded battles under ``spec``; returns whether it was won."""
    from torchrl.envs.utils import step_mdp

    import torchrl_marl_attack as tma
    from torchrl_marl_attack.attacks import build_attack_policy
    from torchrl_marl_attack.envs import BattleRecorder
    from torchrl_marl_attack.pretrained import trained_enemy_ai

    env = tma.make_env(map_name, num_envs=candidates, seed=seed, stream=stream, enemy_ai=trained_enemy_ai(team.metadata))
    policy = build_attack_policy(spec, team, env)
    tenv = team.wrap_env(env)
    recorder = BattleRecorder(env.battle, env_index=index, victim=victim)
    td = tenv.reset()
    recorder.capture()
    with torch.no_grad():
        while True:
            td = tenv.step(policy(td))
            if td["next", "done"][index].any():
                break
            recorder.capture()
            td = step_mdp(td)
    recorder.capture()  # the last step, before any reset
    recorder.save_gif(path, fps=6)
    return bool(td["next", "battle_won"][index].any())


def _battle_gifs(results, fig_decl, path, team=None, env=None, stream="report", **_):
    import dataclasses

    from torchrl_marl_attack.attacks import AttackSpec

    victim, seed = results.grid.victims[0], results.grid.seeds[0]
    found = [c for c in results.grid.select(**{"victim": victim, "seed": seed, **fig_decl["cell"]})]
    if len(found) != 1:
        raise ValueError(f"battle_gifs: {len(found)} cells match {fig_decl['cell']} (need one)")
    cell = found[0]
    spec = cell.spec
    from torchrl_marl_attack.experiments.run import adversary_key

    if cell.adversary is not None and adversary_key(cell) in results.adversaries:
        spec = dataclasses.replace(spec, adversary=results.adversaries[adversary_key(cell)])
    map_name = env.map.name
    index = first_won_battle(team, map_name, seed, stream)
    clean = battle_gif(team, map_name, victim, AttackSpec(), path.parent / "battle_clean.gif", seed, stream, index)
    attacked = battle_gif(team, map_name, victim, spec, path, seed, stream, index)
    return (f"One battle (battle {index} of 16 with seed {seed} of the {stream!r} stream, the first the clean team "
            f"wins), the victim marked: clean ({'won' if clean else 'lost'}) and under `{cell.key}` "
            f"({'won' if attacked else 'lost'})", ["battle_clean.gif", path.name])


FIGURES = {"theta_curves": _theta_curves, "epsilon_sweep": _epsilon_sweep, "l1_ecdf": _l1_ecdf,
           "gradient_heatmap": _gradient_heatmap, "battle_gifs": _battle_gifs, "budget_curve": _budget_curve}


def draw_figures(results, decls: list[dict], out, team=None, env=None, stream: str = "report") -> list[str]:
    """Draws each declared figure into ``out``; returns the report's Markdown lines for them."""
    out = Path(out)
    lines = []
    for decl in decls:
        kind = decl.get("kind")
        if kind not in FIGURES:
            raise ValueError(f"unknown figure kind {kind!r}; choose one of {list(FIGURES)}")
        if decl.get("enabled", True) in (False, "false"):
            continue
        caption = FIGURES[kind](results, decl, out / decl["file"], team=team, env=env, stream=stream)
        if isinstance(caption, tuple):
            text, files = caption
            lines += [text + ":", "", " ".join(f"![{f}]({f})" for f in files), ""]
        else:
            lines += [f"![{caption}]({decl['file']})", ""]
    return lines
