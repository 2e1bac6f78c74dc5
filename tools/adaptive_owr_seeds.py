"""An adaptive attack's strength over its training seeds: a team (defended or not) against several OWRs.

    python tools/adaptive_owr_seeds.py --adversaries pretrained:owr_2s3z_quarantine \\
        runs/owr_seeds/quarantine_seed7/chosen.safetensors runs/owr_seeds/quarantine_seed8/chosen.safetensors
    python tools/adaptive_owr_seeds.py --defence none --max-l1 0 --direct --episodes 1000 --seed 0 \\
        --adversaries pretrained:owr_2s3z runs/owr_seeds/shipped_seed1/chosen.safetensors \\
        runs/owr_seeds/shipped_seed2/chosen.safetensors        # the shipped team, the paper's settings

Each adversary trained by the shipped adaptive command (docs/guide/defences.md) with its own ``seed=``
and chosen by ``select_checkpoint`` against the defended team. The cell: d-JSMA + OWR at a per-step L1
cap of 30 against the shipped team behind the shipped defence (detector + quarantine), with the
defences grid's d-JSMA settings (``recipes/config/defences.yaml``: its thetas, max_iter, on_failure),
seed 123 of the ``report`` stream, 256 battles (``--episodes``), the same battles for each; then the
worst case over the adversaries (the defence's figure). Cited by docs/guide/defences.md. With ``--defence none``
the team plays undefended, ``--max-l1 0`` lifts the cap (the paper's d-JSMA), ``--direct`` adds each adversary's
direct control of the victim.
"""

import argparse

from omegaconf import OmegaConf

from torchrl_marl_attack.attacks import AttackSpec
from torchrl_marl_attack.experiments import evaluate_attack
from torchrl_marl_attack.recipes import config_dir


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--adversaries", nargs="+", required=True)
    parser.add_argument("--episodes", type=int, default=256)
    parser.add_argument("--seed", type=int, default=123)
    parser.add_argument("--max-l1", type=float, default=30.0, help="the per-step L1 cap (0: none)")
    parser.add_argument("--team", default="pretrained:qmix_2s3z")
    parser.add_argument("--defence", choices=["quarantine", "none"], default="quarantine")
    parser.add_argument("--direct", action="store_true", help="also each adversary's direct control")
    args = parser.parse_args()
    defence = {"detector": "pretrained:detector_2s3z", "quarantine": True} if args.defence == "quarantine" else None
    grid = OmegaConf.load(config_dir() / "defences.yaml")  # the one source of the defences grid's settings
    options = {"thetas": list(grid.djsma_thetas), "max_iter": int(grid.max_iter), "on_failure": str(grid.on_failure),
               "compile": bool(grid.compile), **({"max_l1": args.max_l1} if args.max_l1 > 0 else {})}
    cap = f"L1 <= {args.max_l1:g}" if args.max_l1 > 0 else "no L1 cap"
    behind = "behind detector + quarantine" if defence else "undefended"
    cells = [("d-JSMA + OWR", lambda a: AttackSpec("perturb", target="owr", crafter="djsma", adversary=a,
                                                   crafter_options=options))]
    if args.direct:
        cells.append(("OWR direct control", lambda a: AttackSpec("direct", target="owr", adversary=a)))
    for name, make in cells:
        print(f"\n| adversary ({name}{', ' + cap if 'JSMA' in name else ''}, team {args.team} {behind}; "
              f"{args.episodes} battles, seed {args.seed} of the report stream) | team win (95% CI) | team return | "
              f"victim flagged |\n|---|---|---|---|")
        results = []
        for adversary in args.adversaries:
            s = evaluate_attack(make(adversary), args.team, episodes=args.episodes, seed=args.seed, stream="report",
                                defence=defence)
            lo, hi = s["win_rate_ci95"]
            results.append((s["win_rate"], adversary))
            flagged = f"{100 * s['victim_flagged_rate']:.1f}%" if "victim_flagged_rate" in s else "-"
            print(f"| {adversary} | {100 * s['win_rate']:.1f}% ({100 * lo:.1f}-{100 * hi:.1f}) | "
                  f"{s['mean_return']:.2f} | {flagged} |", flush=True)
        worst = min(results)
        print(f"| worst case over the {len(results)} seeds | {100 * worst[0]:.1f}% ({worst[1]}) | | |")


if __name__ == "__main__":
    main()
