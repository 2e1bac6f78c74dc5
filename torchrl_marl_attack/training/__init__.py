"""Training loops: the QMIX team, the OW / OWR adversaries, the robust team that alternates with them, and the
detector
(the recipes' Hydra configs are their schema)."""

from torchrl_marl_attack.training.adversary import train_adversary
from torchrl_marl_attack.training.detector import calibrate_detector, train_detector
from torchrl_marl_attack.training.robust import train_robust_team
from torchrl_marl_attack.training.team import train_team

__all__ = ["train_team", "train_adversary", "train_robust_team", "train_detector", "calibrate_detector"]
