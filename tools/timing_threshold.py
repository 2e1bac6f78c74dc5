"""Choose a timing rule's threshold on the select stream: the team's win rate per threshold and step budget.

The threats grid (``recipes/config/threats.yaml``) reports timed attacks on the report stream;
their thresholds are chosen here, on battles of the ``select`` stream, which the report never plays::

    python tools/timing_threshold.py                                   # advantage rule, direct OWR
    python tools/timing_threshold.py --timing gap --thresholds 0.05 0.1 0.13 0.2
    python tools/timing_threshold.py --fractions 0.25 --battles 500

Prints, per budget (``fraction``) and threshold, the team's win rate, its mean return and the share
of steps attacked; the lowest win rate per budget is marked.
"""

from __future__ import annotations

import argparse

import torch

from torchrl_marl_attack.attacks import AttackSpec
from torchrl_marl_attack.experiments import evaluate_attack


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--team", default="pretrained:qmix_2s3z")
    parser.add_argument("--timing", default="advantage", choices=["advantage", "gap"])
    parser.add_argument("--target", default="owr")
    parser.add_argument("--victim", type=int, default=0)
    parser.add_argument("--fractions", type=float, nargs="+", default=[0.1, 0.25, 0.5])
    parser.add_argument("--thresholds", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.3, 0.4, 0.6])
    parser.add_argument("--battles", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    # every spec is built (and checked) before the first battle
    specs = {(f, t): AttackSpec("direct", target=args.target, victim=args.victim, timing=args.timing,
                                timing_options={"fraction": f, "threshold": t})
             for f in args.fractions for t in args.thresholds}
    print(f"{args.timing} timing, direct {args.target}, victim {args.victim}, {args.battles} battles of seed "
          f"{args.seed} of the select stream")
    print("| at most | threshold | win rate | mean return | steps attacked |")
    print("|---|---|---|---|---|")
    for f in args.fractions:
        rows = [(t, evaluate_attack(specs[f, t], args.team, episodes=args.battles, seed=args.seed, stream="select",
                                    threads=1)) for t in args.thresholds]
        best = min(rows, key=lambda r: (r[1]["win_rate"], r[1]["mean_return"]))[0]
        for t, s in rows:
            print(f"| {f:g} | {t:g}{' (best)' if t == best else ''} | {s['win_rate']:.1%} | {s['mean_return']:.2f} | "
                  f"{s['attacked_step_fraction']:.1%} |", flush=True)


if __name__ == "__main__":
    main()
