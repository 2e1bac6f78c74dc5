"""Train the victim team: recurrent QMIX (or VDN) on the combat scenario.

One run, top to bottom: a vectorised env, TorchRL's ``Collector`` with an
epsilon-greedy masked policy, whole episodes cut out of the stream into a
``TensorDictReplayBuffer``, the recurrent-correct QMIX loss, RMSprop with gradient
clipping and a hard target update, greedy evaluation every ``eval.interval`` steps,
a CSV (or TensorBoard / W&B) log, atomic checkpoints and resume after a kill::

    python recipes/train_team.py                       # 2s3z, the config's defaults
    python recipes/train_team.py map=3m total_steps=300000 eval.interval=20000
    python recipes/train_team.py mixer.kind=vdn network.recurrent=false

Outputs in ``output_dir``: ``last.pt`` (resume state), ``best.safetensors`` and
``final.safetensors`` (team checkpoints, see :mod:`torchrl_marl_attack.pretrained`),
``evaluations.json``, and the logger's files.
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
