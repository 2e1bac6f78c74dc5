"""Robustness evaluations as data: one cell (:func:`evaluate_attack`), a grid of cells with its
resume and launchers, and the report declared next to the grid."""

from torchrl_marl_attack.experiments.cell import evaluate_attack, positive_int

__all__ = ["evaluate_attack", "positive_int"]
