"""Train the victim team: recurrent QMIX (or VDN) on the combat scenario.

    python recipes/train_team.py                       # 2s3z, the config's defaults
    python recipes/train_team.py map=3m total_steps=300000 eval.interval=20000
    python recipes/train_team.py mixer.kind=vdn network.recurrent=false

A Hydra front over :mod:`torchrl_marl_attack.training.team` (what it does, what it writes, its checks).
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from torchrl_marl_attack.training import train_team


@hydra.main(config_path="config", config_name="train_team", version_base=None)
def main(cfg: DictConfig) -> None:
    train_team(cfg)


if __name__ == "__main__":
    sys.exit(main())
