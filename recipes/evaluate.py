"""Front of :mod:`torchrl_marl_attack.recipes.evaluate` (its docstring: what it runs, its options), with the same
command line as ``tma evaluate`` after ``pip install``::

    python recipes/evaluate.py [overrides]
"""

import sys

from torchrl_marl_attack.recipes.evaluate import main

if __name__ == "__main__":
    sys.exit(main())
