"""The shipped team through pymarl's files and back: how it plays when read as pymarl reads it.

    python tools/pymarl_roundtrip.py [--episodes 1000] [--out /tmp/pymarl_shipped]

Writes the shipped QMIX team as a pymarl run (``export_pymarl_team``: agent.th, mixer.th, config.json),
reads it back with ``load_pymarl_team`` (what a user of a pymarl / EPyMARL team does), and plays the
clean battle and d-JSMA + LW (the paper's settings) with both, on the same battles (seed 0 of the
``report`` stream). The two differ in one input only: pymarl feeds a zero last action at a battle's
first step, where this project's battle (and the shipped team's training) has the no-op's one-hot.
Cited by docs/guide/teams.md.
"""

import argparse

from torchrl_marl_attack.attacks import AttackSpec
from torchrl_marl_attack.experiments import evaluate_attack
from torchrl_marl_attack.teams import export_pymarl_team, load_pymarl_team


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--out", default="/tmp/pymarl_shipped")
    args = parser.parse_args()
    paths = export_pymarl_team("pretrained:qmix_2s3z", args.out)
    pymarl = load_pymarl_team(paths["agent"], paths["mixer"], config=paths["config"], label="shipped, read as pymarl")
    cells = {"clean": AttackSpec("none"), "d-JSMA + LW": AttackSpec("perturb", target="lw", crafter="djsma")}
    print(f"| cell ({args.episodes} battles, report stream, seed 0) | shipped team | the same weights through "
          f"pymarl's files |\n|---|---|---|")
    for name, spec in cells.items():
        row = []
        for team in ("pretrained:qmix_2s3z", pymarl):
            s = evaluate_attack(spec, team, episodes=args.episodes, seed=0, stream="report")
            lo, hi = s["win_rate_ci95"]
            row.append(f"{100 * s['win_rate']:.1f}% ({100 * lo:.1f}-{100 * hi:.1f}), return {s['mean_return']:.2f}")
        print(f"| {name} | {row[0]} | {row[1]} |", flush=True)


if __name__ == "__main__":
    main()
