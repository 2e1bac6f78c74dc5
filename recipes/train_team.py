"""Front of :mod:`torchrl_marl_attack.recipes.train_team` (its docstring: what it runs, its options), with the same
command line as ``tma train-team`` after ``pip install``::

    python recipes/train_team.py [overrides]
"""

import sys

from torchrl_marl_attack.recipes.train_team import main

if __name__ == "__main__":
    sys.exit(main())
