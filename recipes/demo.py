"""Front of :mod:`torchrl_marl_attack.recipes.demo` (its docstring: what it runs, its options), with the same
command line as ``tma demo`` after ``pip install``::

    python recipes/demo.py [overrides]
"""

import sys

from torchrl_marl_attack.recipes.demo import main

if __name__ == "__main__":
    sys.exit(main())
