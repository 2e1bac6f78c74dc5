"""Losses, following TorchRL's LossModule conventions."""

from torchrl_marl_attack.objectives.owr import OWRLoss
from torchrl_marl_attack.objectives.qmix import RecurrentQMixerLoss
from torchrl_marl_attack.objectives.stability import ActionStabilityLoss

__all__ = ["ActionStabilityLoss", "OWRLoss", "RecurrentQMixerLoss"]
