"""The detector's study, one call: train (or load), calibrate, evaluate against each attack, report.

``recipes/detector.py`` is its Hydra front (``recipes/config/detector.yaml``); the seed streams
never meet: the detector learns on ``train`` battles, its threshold comes from ``select``
battles, every figure of the report from ``report`` battles.

Writes in ``output_dir``: ``detector.safetensors`` (unless an existing one is given),
``results.json``, ``REPORT.md`` and ``roc.png`` (ROC of "this battle is attacked" per attack),
each atomically.
"""

from __future__ import annotations

import math
from pathlib import Path

from torchrl_marl_attack.defences.detector import evaluate_detector, load_detector, save_detector
from torchrl_marl_attack.training.detector import calibrate_detector, train_detector
from torchrl_marl_attack.utils import atomic_json, atomic_write

__all__ = ["detector_study", "render_detector_report"]


def _pct(x) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}%"


def render_detector_report(results: dict, goals: dict | None = None) -> str:
    """The Markdown report of :func:`~torchrl_marl_attack.defences.detector.evaluate_detector`'s results."""
    meta = results["detector_meta"]
    lines = [f"# Detector of the compromised agent: {results['team']}", "",
             f"Centralised monitor (global state and executed actions; never an agent's own observation). "
             f"Window {results['window']} steps, threshold {results['threshold']:.3f} (calibrated on "
             f"{meta.get('calibration', {}).get('episodes', '?')} clean battles of the select stream for "
             f"{_pct(meta.get('calibration', {}).get('false_alarm'))} false alarms). Trained on "
             f"{meta.get('training', {}).get('episodes', '?')} clean battles of the train stream, held-out "
             f"action accuracy {_pct(meta.get('training', {}).get('validation_accuracy'))}.", "",
             f"{results['episodes']} battles per row, seed {results['seed']} of the {results['stream']} stream "
             f"(every row plays the same battles).", "",
             f"| attack | team win | battles flagged | AUC attacked | AUC victim | victim named within "
             f"{results['within']} steps | victim named | median first flag (step) |",
             "|---|---|---|---|---|---|---|---|"]
    for label, r in results["results"].items():
        auc = lambda k: "-" if k not in r else f"{r[k]:.4f}"  # noqa: E731
        lines.append(f"| {label} | {_pct(r['win_rate'])} | {_pct(r['flagged_rate'])} | {auc('auc_attacked')} | "
                     f"{auc('auc_victim')} | {_pct(r.get('identified_within'))} | {_pct(r.get('identified'))} | "
                     f"{r.get('median_first_flag_step', '-')} |")
    lines += ["", "`clean`'s battles flagged are the false alarms. `+aware`: the attacker who knows the detector "
              "(DetectorAwareTarget: lures the victim only into actions that keep its window's mean surprisal "
              "under the threshold, spending the window's budget; or a fixed per-step cap kappa where given). "
              "`+quarantine`: the team's mitigation, from the step after a flag the flagged agent acts by the "
              "monitor's most likely action (observation attacks only: direct control owns the actuator)."]
    if goals:
        lines += ["", "## Goals", ""]
        lines += [f"- {g}" for g in goals]
    return "\n".join(lines) + "\n"


def _roc_figure(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.8, 4.2))
    for label, r in results["results"].items():
        if "roc" in r:
            ax.plot(r["roc"]["false_alarm"], r["roc"]["detection"], label=f"{label} (AUC {r['auc_attacked']:.3f})",
                    ls="--" if label.endswith("+aware") else "-")
    ax.plot([0, 1], [0, 1], color="grey", lw=0.6)
    ax.set_xlabel("clean battles flagged (false alarm)")
    ax.set_ylabel("attacked battles flagged")
    ax.set_title("Is this battle attacked?")
    ax.legend(fontsize=7, loc="lower right")
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight"))
    plt.close(fig)


def detector_study(team: str, attacks: dict, output_dir, *, detector: str | None = None, train: dict | None = None,
                   calibrate: dict | None = None, evaluate: dict | None = None, aware: dict | None = None,
                   mitigate: bool = False, device="cpu") -> dict:
    """Train + calibrate a detector for ``team`` (or load ``detector``), evaluate it, write the report.

    ``train`` / ``calibrate`` / ``evaluate`` are keyword arguments of :func:`train_detector`,
    :func:`calibrate_detector`, :func:`evaluate_detector`. A detector already in
    ``output_dir/detector.safetensors`` is reused (resume). Every attack is built (checked)
    before the first battle of the evaluation; the training battles come first.
    """
    from torchrl_marl_attack.attacks import AttackSpec
    from torchrl_marl_attack.pretrained import env_for_team, read_metadata, resolve_team_path

    specs = {label: s if isinstance(s, AttackSpec) else AttackSpec.from_dict(dict(s)) for label, s in attacks.items()}
    unknown = sorted(set(aware or {}) - set(specs))
    if unknown:
        raise ValueError(f"aware names attacks {unknown} that are not in attacks {sorted(specs)}")
    out = Path(output_dir)
    path = out / "detector.safetensors" if detector is None else Path(detector)
    env = env_for_team(read_metadata(resolve_team_path(team)), num_envs=1)
    if detector is not None:
        load_detector(path, env=env)  # another map or team size is refused before any battle
    elif not path.exists():
        model, stats = train_detector(team, device=device, **(train or {}))
        calibration = calibrate_detector(model, team, device=device, **(calibrate or {}))
        save_detector(path, model, map_name=env.map.name, team=str(team),
                      extra={"training": stats, "calibration": calibration})
    results = evaluate_detector(str(path), team, specs, device=device, aware=aware, mitigate=mitigate,
                                **(evaluate or {}))
    results["detector"] = str(path)
    atomic_json(results, out / "results.json")
    _roc_figure(results, out / "roc.png")
    report = render_detector_report(results)
    atomic_write(out / "REPORT.md", lambda tmp: Path(tmp).write_text(report))
    return results
