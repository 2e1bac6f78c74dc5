"""Vectorised evaluation and the statistics the project reports."""

from torchrl_marl_attack.evaluation.evaluate import EvaluationResult, evaluate
from torchrl_marl_attack.evaluation.stats import mean_ci, proportion_ci

__all__ = ["EvaluationResult", "evaluate", "mean_ci", "proportion_ci"]
