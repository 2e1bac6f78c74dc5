"""Policies and network modules."""

from torchrl_marl_attack.modules.heuristic import FocusFirePolicy, RandomLegalPolicy, sample_legal

__all__ = ["FocusFirePolicy", "RandomLegalPolicy", "sample_legal"]
