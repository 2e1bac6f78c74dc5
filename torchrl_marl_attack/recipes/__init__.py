"""The recipes: Hydra apps over the library, each with its YAML config in ``recipes/config/`` (inside the
package, so that they run after ``pip install``). Run one with the ``tma`` command (:mod:`torchrl_marl_attack.cli`),
``python -m torchrl_marl_attack.recipes.<name>`` or, in a checkout, ``python recipes/<name>.py``; all take the
same Hydra overrides. :data:`RECIPES` names them, :func:`config_dir` is where their configs live.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["RECIPES", "config_dir"]

#: command name (``tma <name>``) -> module of :mod:`torchrl_marl_attack.recipes`
RECIPES = {
    "evaluate": "evaluate",
    "robustness": "robustness",
    "paper": "paper",
    "train-team": "train_team",
    "train-adversary": "train_adversary",
    "train-robust-team": "train_robust_team",
    "select": "select_checkpoint",
    "detector": "detector",
    "compare-runs": "compare_runs",
    "leaderboard": "leaderboard",
    "across-teams": "across_teams",
    "results-page": "results_page",
    "import-pymarl": "import_pymarl",
    "demo": "demo",
}


def config_dir() -> Path:
    """The folder of the recipes' Hydra configs (``compose_config(config_dir(), "paper")``).

        >>> (config_dir() / "paper.yaml").is_file()
        True
    """
    return Path(__file__).resolve().parent / "config"
