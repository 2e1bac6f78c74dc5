"""Front of :mod:`torchrl_marl_attack.recipes.train_adversary` (its docstring: what it runs, its options), with the same
command line as ``tma train-adversary`` after ``pip install``::

    python recipes/train_adversary.py [overrides]
"""

import sys

from torchrl_marl_attack.recipes.train_adversary import main

if __name__ == "__main__":
    sys.exit(main())
