"""A documentation page from a finished run's results.json: its declared tables and claims, with the command.

    tma results-page runs/paper/results.json --out docs/results/paper.md --title "The paper's tables"

The front of :func:`torchrl_marl_attack.experiments.pages.main`.
"""

import sys

from torchrl_marl_attack.experiments.pages import main as _main


def main(argv=None) -> int:
    return _main(sys.argv[1:] if argv is None else argv)


if __name__ == "__main__":
    sys.exit(main())
