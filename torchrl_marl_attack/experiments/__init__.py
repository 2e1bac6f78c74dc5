"""Robustness evaluations as data: one cell (:func:`evaluate_attack`), a grid of cells keyed by
structured keys (:class:`Grid`, :class:`CellKey`), its resumable run in-process or on Ray
(:func:`run_grid`), and the report declared beside the grid (:func:`write_report`).

    >>> from torchrl_marl_attack.experiments import Grid, run_grid, write_report
    >>> grid = Grid.from_dict({"sections": {"direct": {"episodes": 8, "spec": {"threat": "direct"},
    ...                                                "axes": {"target": {"values": ["random", "lw"]}}}}})
    >>> results = run_grid(grid, "pretrained:qmix_2s3z", "outputs/doctest_grid", progress=False)  # doctest: +SKIP
    >>> results.get("direct", target="lw")["win_rate"]  # doctest: +SKIP
"""

from torchrl_marl_attack.experiments.adversaries import train_adversaries
from torchrl_marl_attack.experiments.cell import evaluate_attack, positive_int
from torchrl_marl_attack.experiments.compare import compare_runs
from torchrl_marl_attack.experiments.config import compose_config
from torchrl_marl_attack.experiments.grid import AdversaryRef, Cell, CellKey, Grid, select_sections
from torchrl_marl_attack.experiments.report import check_claims, check_report, render_report, same_l1_comparison, write_report
from torchrl_marl_attack.experiments.run import (LAUNCHERS, GridResults, MissingCellError, default_workers,
                                                 missing_adversaries, run_grid, signature)
from torchrl_marl_attack.experiments.teams import (TeamGridResults, across_teams, claims_across_teams, run_team_grid,
                                                 write_across_teams)

__all__ = ["compare_runs", "compose_config", "evaluate_attack", "positive_int", "AdversaryRef", "Cell", "CellKey", "Grid", "GridResults",
           "MissingCellError", "default_workers", "missing_adversaries", "select_sections", "run_grid", "signature", "LAUNCHERS", "render_report", "check_claims", "check_report",
           "same_l1_comparison", "write_report", "TeamGridResults", "across_teams", "run_team_grid",
           "claims_across_teams", "write_across_teams", "train_adversaries"]
