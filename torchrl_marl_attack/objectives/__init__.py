"""Losses, following TorchRL's LossModule conventions."""

from torchrl_marl_attack.objectives.owr import OWRLoss
from torchrl_marl_attack.objectives.qmix import RecurrentQMixerLoss

__all__ = ["OWRLoss", "RecurrentQMixerLoss"]
