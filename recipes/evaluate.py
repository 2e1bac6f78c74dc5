"""Evaluate a team: N greedy battles in parallel, a summary table and ``results.json``.

    python recipes/evaluate.py                                   # the shipped 2s3z team, 1000 battles
    python recipes/evaluate.py checkpoint=outputs/train_team/3m_seed0/best.safetensors episodes=500
    python recipes/evaluate.py episodes=200 seed=3 device=cuda
    python recipes/evaluate.py attack=direct target=owr victim=0 episodes=500
    python recipes/evaluate.py attack=absent victim=0          # diagnostic: the team without agent 0
    python recipes/evaluate.py attack=perturb target=lw crafter=djsma episodes=200
    python recipes/evaluate.py attack=perturb target=lw crafter=jsma crafter_options.theta=0.9

``results.json`` (in ``output_dir``) holds ``win_rate``, ``mean_return``, their 95%
confidence intervals, ``episodes`` and the run's settings; an attacked run
(``attack=perturb``) adds ``target_success_rate``, ``misclassification_rate``,
``mean_l1``, ``mean_l0``, ``mean_linf`` (per attacked step, with intervals). It is
written atomically.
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
