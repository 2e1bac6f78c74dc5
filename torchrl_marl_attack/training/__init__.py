"""Training loops: the QMIX team and the OW / OWR adversaries (the recipes' Hydra configs are their schema)."""

from torchrl_marl_attack.training.adversary import train_adversary
from torchrl_marl_attack.training.team import train_team

__all__ = ["train_team", "train_adversary"]
