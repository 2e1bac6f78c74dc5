"""Front of :mod:`torchrl_marl_attack.recipes.compare_runs` (its docstring: what it runs, its options), with the same
command line as ``tma compare-runs`` after ``pip install``::

    python recipes/compare_runs.py [overrides]
"""

import sys

from torchrl_marl_attack.recipes.compare_runs import main

if __name__ == "__main__":
    sys.exit(main())
