"""The ``tma`` command: every recipe after ``pip install``, with its Hydra overrides.

    tma evaluate attack=perturb target=owr crafter=djsma episodes=100
    tma robustness team=pretrained:qmix_2s3z output_dir=outputs/robustness/2s3z episodes=200
    tma paper --config-name paper_quick
    tma train-team env=vmas_navigation
    tma --help                      # the recipes;  tma <recipe> --help: its config and overrides (Hydra's)

``tma <recipe> ...`` is ``python recipes/<module>.py ...`` of a checkout (the same Hydra app, the same
config files, shipped inside the package: :func:`torchrl_marl_attack.recipes.config_dir`).
"""

from __future__ import annotations

import importlib
import sys

from torchrl_marl_attack.recipes import RECIPES

__all__ = ["main"]


def _summary(module_name: str) -> str:
    module = importlib.import_module(f"torchrl_marl_attack.recipes.{module_name}")
    return (module.__doc__ or "").strip().split("\n")[0]


def usage() -> str:
    width = max(map(len, RECIPES))
    lines = ["usage: tma <recipe> [Hydra overrides ...]   (tma <recipe> --help: its config)", "", "recipes:"]
    lines += [f"  {name.ljust(width)}  {_summary(module)}" for name, module in RECIPES.items()]
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    name = argv[0]
    module_name = RECIPES.get(name) or (name if name in RECIPES.values() else None)
    if module_name is None:
        print(f"tma: unknown recipe {name!r}; choose one of {sorted(RECIPES)}\n\n{usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(f"torchrl_marl_attack.recipes.{module_name}")
    sys.argv = [f"tma {name}", *argv[1:]]  # Hydra (and demo's argparse) read the command line from sys.argv
    result = module.main()
    return result if isinstance(result, int) else 0


if __name__ == "__main__":
    sys.exit(main())
