"""Choose a checkpoint by a command: every candidate on the same held-out battles, the choice recorded.

    python recipes/select_checkpoint.py kind=team \
        'candidates=[outputs/train_team/2s3z_seed1/best.safetensors,outputs/train_team/2s3z_seed1/final.safetensors]'
    python recipes/select_checkpoint.py kind=adversary episodes=1000 \
        'candidates=[pretrained:owr_2s3z,outputs/train_adversary/run/best.safetensors]' output=owr.safetensors

Battles come from the ``select`` seed stream (:mod:`torchrl_marl_attack.seeding`), never
those of training, in-run evaluation or reports. Writes ``selection.json`` (every
candidate's score, the criterion, the stream and seed) and the chosen checkpoint with the
same record in its metadata (``output``, default ``output_dir/chosen.safetensors``), both
atomically. The work is :func:`torchrl_marl_attack.selection.select_checkpoint`.
"""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from torchrl_marl_attack.selection import select_checkpoint
from torchrl_marl_attack.utils import atomic_json


def run(cfg: DictConfig):
    candidates = OmegaConf.to_container(cfg.candidates, resolve=True) if cfg.candidates is not None else None
    threads = cfg.threads
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads must be an integer >= 1, got {threads!r}")
    torch.set_num_threads(threads)
    out = Path(cfg.output_dir)
    output = Path(cfg.output) if cfg.get("output") else out / "chosen.safetensors"
    selection = select_checkpoint(candidates, str(cfg.kind), output=output, team=cfg.get("team"),
                                  episodes=cfg.episodes, seed=cfg.seed, parallel=cfg.parallel, device=cfg.device,
                                  defence=OmegaConf.to_container(cfg.defence, resolve=True) if cfg.get("defence") else None,
                                  progress=True)
    atomic_json(selection.to_dict(), out / "selection.json")
    print(f"\n{selection.kind} selection on {selection.scores[0].episodes} battles of seed {cfg.seed} of the "
          f"'select' stream; criterion: {selection.criterion}\n")
    print("| rank | candidate | team win rate (95% CI) | team mean return |")
    print("|---|---|---|---|")
    for i, s in enumerate(selection.scores, 1):
        win = "no win in this task" if s.win_rate is None else f"{s.win_rate:.1%} ({s.win_rate_ci95[0]:.1%}-{s.win_rate_ci95[1]:.1%})"
        print(f"| {i} | {s.candidate} | {win} | {s.mean_return:.2f} |")
    print(f"\nchosen: {selection.chosen} -> {output}")
    return selection


@hydra.main(config_path="config", config_name="select_checkpoint", version_base=None)
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    sys.exit(main())
