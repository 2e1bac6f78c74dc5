"""Train a learned target policy, OW (lambda_=0) or OWR (lambda_>0), against a frozen team.

The adversary controls the victim's action directly (everyone else follows the frozen
team policy) and learns by DQN, on the victim's observation, to minimise the team
reward; OWR adds lambda * d_diff^2 (see :class:`torchrl_marl_attack.objectives.OWRLoss`)::

    python recipes/train_adversary.py                        # OW against the shipped 2s3z team
    python recipes/train_adversary.py lambda_=0.1            # OWR
    python recipes/train_adversary.py team=outputs/train_team/2s3z_seed0/best.safetensors victim=1

Outputs in ``output_dir``: ``last.pt`` (resume), ``best.safetensors`` (lowest team win
rate, then reward, under direct control), ``final.safetensors``, ``evaluations.json``.
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from torchrl_marl_attack.training import train_adversary


@hydra.main(config_path="config", config_name="train_adversary", version_base=None)
def main(cfg: DictConfig) -> None:
    train_adversary(cfg)


if __name__ == "__main__":
    sys.exit(main())
