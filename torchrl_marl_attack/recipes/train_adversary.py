"""Train a learned target policy, OW (lambda_=0) or OWR (lambda_>0), against a frozen team (continuous actions: TD3).

    python recipes/train_adversary.py                        # OW against the shipped 2s3z team
    python recipes/train_adversary.py lambda_=0.1            # OWR
    python recipes/train_adversary.py team=outputs/train_team/2s3z_seed0/best.safetensors victim=1
    python recipes/train_adversary.py team=runs/examples/mappo/team.yaml total_steps=200000   # a continuous team: TD3

A Hydra front over :mod:`torchrl_marl_attack.training.adversary` (what it does, what it writes, its checks).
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
