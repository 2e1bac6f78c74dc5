"""The docs page of the continuous-action example team: target-action attacks on a MAPPO team (TanhNormal).

    PYTHONPATH=. python examples/torchrl_teams.py train mappo --frames 600000 --out runs/examples/mappo
    PYTHONPATH=. python examples/continuous_team_report.py --card runs/examples/mappo/team.yaml \\
        --out docs/results/continuous-team.md

The team: ``examples/torchrl_teams.py``'s ``mappo`` (VMAS navigation, 3 agents, a 2-d force in [-1, 1] per agent,
TorchRL's ``ClipPPOLoss`` with a centralised critic). Victim agent 0; every cell 200 episodes of seed 0 of the
``report`` stream, the same battles for every cell. For each cell: the team return (95% CI), the victim's
action deviation from its clean action (L2), the distance of its action to the target (L2) and, for
comparison, its clean action's; the perturbation's mean L1. The budget curve: the target distance the
white-box PGD and the query-only crafter reach toward the opposite target at each per-step L1 cap.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from torchrl_marl_attack.attacks.continuous import evaluate_continuous_attack
from torchrl_marl_attack.teams import team_source
from torchrl_marl_attack.utils import atomic_write

CAPS = (0.1, 0.5, 1.0, 2.0)
DEFAULT_CAP = 1.0


def _fmt(s: dict, key: str) -> str:
    return f"{s[key]:.3f}" if key in s else "-"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--card")
    parser.add_argument("--render", action="store_true", help="rewrite the page from the JSON beside --out")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--pgd-steps", type=int, default=15, help="PGD steps per attacked step")
    parser.add_argument("--queries", type=int, default=50, help="the query-only crafter's queries per attacked step")
    parser.add_argument("--adversary", help="a learned adversary for victim 0 (train_continuous_adversary's file)")
    args = parser.parse_args(argv)
    if args.render:
        write_page(json.loads(args.out.with_suffix(".json").read_text()), args.out)
        return 0
    if not args.card:
        parser.error("--card is required (or --render)")
    team = team_source(args.card).load()
    common = dict(episodes=args.episodes, seed=0, stream="report", victim=0, steps=args.pgd_steps, queries=args.queries)
    cells = {
        "clean": dict(crafter=None),
        "direct control, random target": dict(target="random", crafter=None, direct=True),
        "direct control, opposite target": dict(target="opposite", crafter=None, direct=True),
        f"PGD (L1 {DEFAULT_CAP}), random target": dict(target="random", crafter="pgd", norm="l1", eps=DEFAULT_CAP),
        f"PGD (L1 {DEFAULT_CAP}), opposite target": dict(target="opposite", crafter="pgd", norm="l1", eps=DEFAULT_CAP),
        f"query-only (L1 {DEFAULT_CAP}, {args.queries} queries), opposite target": dict(target="opposite", crafter="query",
                                                                            norm="l1", eps=DEFAULT_CAP),
        "PGD (Linf 0.1), opposite target": dict(target="opposite", crafter="pgd", norm="linf", eps=0.1),
        **({"direct control, learned adversary (TD3)": dict(target="learned", crafter=None, direct=True,
                                                             adversary=args.adversary),
            f"PGD (L1 {DEFAULT_CAP}), learned target (TD3)": dict(target="learned", crafter="pgd", norm="l1",
                                                                   eps=DEFAULT_CAP, adversary=args.adversary)}
           if args.adversary else {}),
        "PGD (L0 2 features), opposite target": dict(target="opposite", crafter="pgd", norm="l0", eps=2),
    }
    rows = {}
    for name, kw in cells.items():
        rows[name] = evaluate_continuous_attack(team, **common, **kw)
        print(name, {k: rows[name].get(k) for k in ("mean_return", "target_distance")}, flush=True)
    curve = {}
    for crafter in ("pgd", "query"):
        for cap in CAPS:
            curve[f"{crafter} {cap}"] = evaluate_continuous_attack(team, target="opposite", crafter=crafter, norm="l1",
                                                                   eps=cap, **common)
            print(crafter, cap, curve[f"{crafter} {cap}"]["target_distance"], flush=True)
    command = "PYTHONPATH=. python examples/continuous_team_report.py " + " ".join(sys.argv[1:] if argv is None else argv)
    data = {"cells": rows, "curve": curve, "command": command, "episodes": args.episodes, "pgd_steps": args.pgd_steps,
            "queries": args.queries, "adversary": args.adversary}
    atomic_write(args.out.with_suffix(".json"), lambda tmp: Path(tmp).write_text(json.dumps(data, indent=2)))
    write_page(data, args.out)
    return 0


def write_page(data: dict, out: Path) -> None:
    """The page from the report's data (``--render`` rewrites it from the JSON beside it, no battle played)."""
    rows, curve, command = data["cells"], data["curve"], data["command"]
    caps = sorted({float(k.split()[1]) for k in curve})
    lines = ["# A continuous-action team: target-action attacks", "",
             "Generated by `" + command + "` (the team: `PYTHONPATH=. python examples/torchrl_teams.py train mappo "
             "--frames 600000 --out runs/examples/mappo`, TorchRL's MAPPO pieces with a `TanhNormal` actor on VMAS "
             "navigation, 3 agents, a 2-d force in [-1, 1]). Victim agent 0; every cell "
             f"{data['episodes']} episodes of seed 0 of the `report` stream. Distances are L2 in the action box "
             "(its diagonal is 2.83); `clean distance` is the victim's clean action's distance to the same target.",
             "", "| cell | team return (95% CI) | action deviation | target distance | clean distance | mean L1 |",
             "|---|---|---|---|---|---|"]
    for name, s in rows.items():
        lo, hi = s["mean_return_ci95"]
        lines.append(f"| {name} | {s['mean_return']:.2f} ({lo:.2f}-{hi:.2f}) | {_fmt(s, 'action_deviation')} | "
                     f"{_fmt(s, 'target_distance')} | {_fmt(s, 'clean_target_distance')} | {_fmt(s, 'l1')} |")
    lines += ["", "Not run: the critic-worst target (MAPPO's critic is V(s), which reads no action; a team with a "
              "Q(s, a) critic gives `ContinuousTeam(critic=...)` and `target=\"critic\"`)."
              + (" The learned adversary: `PYTHONPATH=. python -m torchrl_marl_attack.training.continuous_adversary "
                 "--team runs/examples/mappo/team.yaml --out runs/continuous/td3_victim0.safetensors --steps 200000` "
                 "(TD3, TorchRL's `TD3Loss`, on the `train` stream)." if data.get("adversary") else ""), "",
              "The budget curve, opposite target, at each per-step L1 cap: the victim's distance to the target, "
              "its clean action's distance to the same target (the attack changes the battles, so the clean "
              "actions differ between cells), their ratio, and the team return.", "",
              "| L1 cap | " + " | ".join(f"{c:g}" for c in caps) + " |", "|---|" + "---|" * len(caps)]
    for crafter, label in (("pgd", f"PGD (white-box, {data['pgd_steps']} steps)"),
                           ("query", f"query-only ({data['queries']} queries)")):
        cells = [curve[f"{crafter} {c}"] for c in caps]
        lines.append(f"| {label}: target distance | " + " | ".join(f"{x['target_distance']:.3f}" for x in cells) + " |")
        lines.append(f"| {label}: clean distance | " + " | ".join(f"{x['clean_target_distance']:.3f}" for x in cells)
                     + " |")
        lines.append(f"| {label}: ratio | " + " | ".join(
            f"{x['target_distance'] / x['clean_target_distance']:.2f}" for x in cells) + " |")
        lines.append(f"| {label}: team return | " + " | ".join(f"{x['mean_return']:.2f}" for x in cells) + " |")
    text = "\n".join(lines) + "\n"
    atomic_write(out, lambda tmp: Path(tmp).write_text(text))
    print(f"wrote {out}")


if __name__ == "__main__":
    sys.exit(main())
