"""Evaluate a team: N greedy battles in parallel, a summary table and ``results.json``.

    python recipes/evaluate.py                                   # the shipped 2s3z team, 1000 battles
    python recipes/evaluate.py checkpoint=outputs/train_team/3m_seed0/best.safetensors episodes=500
    python recipes/evaluate.py episodes=200 seed=3 device=cuda
    python recipes/evaluate.py attack=direct target=owr victim=0 episodes=500
    python recipes/evaluate.py attack=absent victim=0          # diagnostic: the team without agent 0
    python recipes/evaluate.py attack=perturb target=lw crafter=djsma episodes=200
    python recipes/evaluate.py attack=perturb target=lw crafter=jsma crafter_options.theta=0.9

A Hydra front over :mod:`torchrl_marl_attack.experiments.config` (what it does, what it writes, its checks).
"""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from torchrl_marl_attack.experiments.config import run


@hydra.main(config_path="config", config_name="evaluate", version_base=None)
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    sys.exit(main())
