"""Front of :mod:`torchrl_marl_attack.recipes.robustness` (its docstring: what it runs, its options), with the same
command line as ``tma robustness`` after ``pip install``::

    python recipes/robustness.py [overrides]
"""

import sys

from torchrl_marl_attack.recipes.robustness import main

if __name__ == "__main__":
    sys.exit(main())
