"""Choose the query-only d-JSMA's SPSA settings on the select stream: win rate, queries and L1 per setting.

The threats grid (``recipes/config/threats.yaml``) reports on the report stream; the SPSA directions
of its ``queries_chosen`` section are chosen here, on battles of the ``select`` stream::

    python tools/query_directions.py                                # 32/8, 48/8, 32/4, 64/8
    python tools/query_directions.py --settings 48/8 48/6 --battles 500

Each setting is ``directions/reuse`` (random +-1 directions per estimate / iterations one estimate
serves); the crafter is the threats grid's query-only d-JSMA (thetas 0.5, 1, 2; 20 iterations
each; the clean observation sent where the target is not reached) toward the shipped OWR.
"""

from __future__ import annotations

import argparse

import torch

from torchrl_marl_attack.attacks import AttackSpec
from torchrl_marl_attack.experiments import evaluate_attack


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--team", default="pretrained:qmix_2s3z")
    parser.add_argument("--settings", nargs="+", default=["32/8", "48/8", "32/4", "64/8"])
    parser.add_argument("--battles", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    specs = {}
    for setting in args.settings:  # every spec built (and checked) before the first battle
        try:
            directions, reuse = (int(v) for v in setting.split("/"))
        except ValueError:
            raise SystemExit(f"setting {setting!r} must be directions/reuse, e.g. 48/8") from None
        specs[setting] = AttackSpec("perturb", target="owr", crafter="djsma",
                                    crafter_options={"thetas": [0.5, 1.0, 2.0], "max_iter": 20, "on_failure": "clean"},
                                    access="queries", access_options={"estimator": "spsa", "directions": directions,
                                                                      "reuse": reuse, "fd_step": 0.01})
    print(f"query-only d-JSMA + OWR, {args.battles} battles of seed {args.seed} of the select stream")
    print("| directions/reuse | win rate (95% CI) | queries per attacked step | mean L1 |")
    print("|---|---|---|---|")
    for setting, spec in specs.items():
        s = evaluate_attack(spec, args.team, episodes=args.battles, seed=args.seed, stream="select", threads=1)
        lo, hi = s["win_rate_ci95"]
        print(f"| {setting} | {s['win_rate']:.1%} ({lo:.1%}-{hi:.1%}) | {s['mean_queries']:.1f} | {s['mean_l1']:.2f} |",
              flush=True)


if __name__ == "__main__":
    main()
