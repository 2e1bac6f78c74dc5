"""The robustness report of any team: the two-step attack, every agent as victim, on the team's own task.

    python recipes/train_team.py env=vmas_navigation            # a team of a VMAS built-in ...
    python recipes/robustness.py team=outputs/train_team/vmas_navigation_seed0/best.safetensors \
        output_dir=outputs/robustness/vmas_navigation             # ... and its report
    python recipes/robustness.py team=pretrained:qmix_2s3z output_dir=outputs/robustness/2s3z episodes=200
    python recipes/robustness.py team=path/to/team.yaml output_dir=...   # a team trained elsewhere (a team card)
    python recipes/robustness.py team=... output_dir=... launcher=ray   # each cell a Ray task
    python recipes/robustness.py --config-name threats output_dir=outputs/threats   # threat models (2s3z)

A composition of library pieces: the grid and report of ``recipes/config/grid/robustness.yaml``,
:func:`~torchrl_marl_attack.experiments.run_grid` (checks first, resume by content hash, atomic
results), :func:`~torchrl_marl_attack.experiments.write_report` (``REPORT.md``, ``results.json``,
figures). The task (the battle, ``vmas:...``, ``pettingzoo:...``) is read from the team's checkpoint or its
team card (:func:`~torchrl_marl_attack.teams.read_team_card`: a TorchRL module's factory, weights and task).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from torchrl_marl_attack.experiments import Grid, check_report, run_grid, select_sections, write_report
from torchrl_marl_attack.teams import team_source

#: every episode of the report comes from this seed stream (never the training, in-run evaluation or
#: selection episodes)
REPORT_STREAM = "report"


def robustness(cfg: DictConfig) -> dict:
    start = time.perf_counter()
    source = team_source(cfg.team)  # a missing or foreign file, an unknown factory: refused here
    cfg.task = source.metadata["map"]
    grid_dict = select_sections(OmegaConf.to_container(cfg.grid, resolve=True), cfg.get("sections"))
    grid = Grid.from_dict(grid_dict, n_agents=source.n_agents())  # every cell checked before any episode
    check_report(grid, grid.report, partial=bool(cfg.get("sections")))
    results = run_grid(grid, cfg.team, Path(cfg.output_dir), device=cfg.device, threads=int(cfg.threads),
                       stream=REPORT_STREAM, launcher=cfg.launcher, ray_address=cfg.ray_address,
                       workers=cfg.get("workers"),
                       defence=OmegaConf.to_container(cfg.defence, resolve=True) if cfg.get("defence") else None)
    command = " ".join(["python recipes/robustness.py"] + sys.argv[1:])
    result = write_report(results, grid.report, cfg.output_dir, command=command, stream=REPORT_STREAM,
                          device=cfg.device, threads=int(cfg.threads), wall_s=time.perf_counter() - start,
                          figures=bool(cfg.figures), partial=bool(cfg.get("sections")),
                          config=OmegaConf.to_container(cfg, resolve=True))
    print(f"\nwrote {Path(cfg.output_dir) / 'REPORT.md'} in {result['meta']['wall_s'] / 60:.1f} min")
    return result


@hydra.main(config_path="config", config_name="robustness", version_base=None)
def main(cfg: DictConfig) -> None:
    robustness(cfg)


if __name__ == "__main__":
    sys.exit(main())
