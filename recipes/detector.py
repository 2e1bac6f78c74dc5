"""Front of :mod:`torchrl_marl_attack.recipes.detector` (its docstring: what it runs, its options), with the same
command line as ``tma detector`` after ``pip install``::

    python recipes/detector.py [overrides]
"""

import sys

from torchrl_marl_attack.recipes.detector import main

if __name__ == "__main__":
    sys.exit(main())
