"""Defences of a c-MARL team and what they are measured against (the paper's "Discussion on Defense").

* :mod:`~torchrl_marl_attack.defences.training_attack`: adversarial team training, every agent
  a potential adversary (used by :func:`~torchrl_marl_attack.training.train_team` through its
  ``adversarial`` config and by :func:`~torchrl_marl_attack.training.train_robust_team`).
"""

from torchrl_marl_attack.defences.training_attack import (
    FORCED_KEY,
    TRAINING_ATTACKS,
    TrainingAttack,
    check_training_attack,
    make_training_attack,
)

__all__ = ["FORCED_KEY", "TRAINING_ATTACKS", "TrainingAttack", "check_training_attack", "make_training_attack"]
