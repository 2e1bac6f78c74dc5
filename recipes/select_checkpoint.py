"""Front of :mod:`torchrl_marl_attack.recipes.select_checkpoint` (its docstring: what it runs, its options), with the same
command line as ``tma select-checkpoint`` after ``pip install``::

    python recipes/select_checkpoint.py [overrides]
"""

import sys

from torchrl_marl_attack.recipes.select_checkpoint import main

if __name__ == "__main__":
    sys.exit(main())
