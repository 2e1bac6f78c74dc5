"""Confidence intervals for the figures the project reports."""

from __future__ import annotations

import math

import torch

__all__ = ["mean_ci", "proportion_ci"]

Z95 = 1.959963984540054


def mean_ci(values: torch.Tensor) -> tuple[float, float, float]:
    """Mean and normal-approximation 95% interval ``(mean, low, high)``."""
    values = values.detach().double().flatten()
    n = values.numel()
    if n == 0:
        raise ValueError("mean_ci needs at least one value")
    mean = values.mean().item()
    half = Z95 * values.std(unbiased=True).item() / math.sqrt(n) if n > 1 else float("nan")
    return mean, mean - half, mean + half


def proportion_ci(successes: torch.Tensor) -> tuple[float, float, float]:
    """Rate and Wilson score 95% interval ``(rate, low, high)`` of a bool tensor.

    Wilson's interval stays inside [0, 1] and is sensible at rates of 0 or 1,
    which the attack results hit (a 0% win rate over 500 battles is not "0 +- 0").
    """
    s = successes.detach().flatten()
    n = s.numel()
    if n == 0:
        raise ValueError("proportion_ci needs at least one value")
    p = s.double().mean().item()
    z2 = Z95**2
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = Z95 * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return p, max(0.0, centre - half), min(1.0, centre + half)
