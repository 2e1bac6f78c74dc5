"""A robustness leaderboard from finished runs: the clean score and the worst case per threat model of each.

    tma leaderboard shipped=runs/paper/results.json mine=runs/robustness/mine/results.json --out leaderboard.md

The front of :func:`torchrl_marl_attack.experiments.leaderboard.main` (its docstring: the threat models, the rows).
"""

import sys

from torchrl_marl_attack.experiments.leaderboard import main as _main


def main(argv=None) -> int:
    return _main(sys.argv[1:] if argv is None else argv)


if __name__ == "__main__":
    sys.exit(main())
