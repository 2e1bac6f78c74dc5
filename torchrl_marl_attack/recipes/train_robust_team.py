"""Train a robust team: every agent a potential adversary, alternating with the adversaries (ATLA).

    python recipes/train_robust_team.py                             # 2s3z, from the shipped team, 2 phases
    python recipes/train_robust_team.py adversarial.p=0.3 adversarial.mix.owr=0 atla.phases=1   # LW only

A Hydra front over :func:`torchrl_marl_attack.training.train_robust_team` (what it does, what it
writes, its checks); the adversary phases use ``train_adversary.yaml`` with ``atla.adversary_overrides``.
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from torchrl_marl_attack.experiments import compose_config
from torchrl_marl_attack.training import train_robust_team
from torchrl_marl_attack.training.robust import check_atla


@hydra.main(config_path="config", config_name="train_robust_team", version_base=None)
def main(cfg: DictConfig) -> None:
    check_atla(cfg)  # before the adversary config is composed
    adversary_cfg = compose_config("recipes/config", "train_adversary", list(cfg.atla.adversary_overrides))
    train_robust_team(cfg, adversary_cfg)


if __name__ == "__main__":
    sys.exit(main())
