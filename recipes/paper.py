"""Front of :mod:`torchrl_marl_attack.recipes.paper` (its docstring: what it runs, its options), with the same
command line as ``tma paper`` after ``pip install``::

    python recipes/paper.py [overrides]
"""

import sys

from torchrl_marl_attack.recipes.paper import main

if __name__ == "__main__":
    sys.exit(main())
