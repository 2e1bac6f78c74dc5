"""The paper end to end: the two-step attack on 2s3z, every table and figure, one command.

    python recipes/paper.py                               # shipped team and adversaries (README's main command)
    python recipes/paper.py --config-name paper_quick     # a few minutes' look
    python recipes/paper.py episodes.table2=500 seed=1    # Hydra overrides
    python recipes/paper.py launcher=ray                  # each cell a Ray task (pip install -e ".[ray]")
    python recipes/paper.py launcher=ray ray_address=auto 'grid.seeds=[0,1,2,3,4]' grid.victims=all  # a cluster
    python recipes/paper.py retrain=true                  # train the team and the adversaries first (hours)
    python recipes/paper.py train_missing=true            # train the per-victim adversaries not shipped
    python recipes/paper.py --config-name table1          # Table 1 alone (sections=[table1])

A composition of library pieces: the grid and its report are data
(``recipes/config/grid/paper.yaml``, :class:`torchrl_marl_attack.experiments.Grid`),
:func:`~torchrl_marl_attack.experiments.run_grid` runs it (checks first, resume by
content hash, atomic results, progress), :func:`~torchrl_marl_attack.experiments.write_report`
writes ``REPORT.md``, ``results.json`` and the figures to ``output_dir``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from torchrl_marl_attack.envs.maps import get_map
from torchrl_marl_attack.experiments import (Grid, check_report, compose_config, missing_adversaries, run_grid,
                                          select_sections, train_adversaries, write_report)
from torchrl_marl_attack.pretrained import read_metadata, resolve_team_path
from torchrl_marl_attack.training import train_team

CONFIG = Path(__file__).resolve().parent / "config"
#: every battle of the report comes from this seed stream (torchrl_marl_attack.seeding): never the
#: battles the team and the adversaries were trained, evaluated in-run or selected on
REPORT_STREAM = "report"


def paper(cfg: DictConfig) -> dict:
    start = time.perf_counter()
    out = Path(cfg.output_dir)
    team_cfg = compose_config(CONFIG, "train_team", cfg.retrain_team) if cfg.retrain else None
    map_name = team_cfg.map if cfg.retrain else read_metadata(resolve_team_path(cfg.team))["map"]
    grid_dict = OmegaConf.to_container(cfg.grid, resolve=True)
    grid_dict = select_sections(grid_dict, cfg.sections)  # a part of the grid (e.g. --config-name table1)
    grid = Grid.from_dict(grid_dict, n_agents=get_map(map_name).n_agents)  # every cell checked before training
    check_report(grid, grid.report, partial=bool(cfg.sections))  # and every table's and claim's cells
    team, adversaries = cfg.team, {}
    training = dict(seed=int(cfg.seed), device=cfg.device, overrides=list(cfg.retrain_adversary))
    run = dict(device=cfg.device, threads=int(cfg.threads), stream=REPORT_STREAM, launcher=cfg.launcher,
               ray_address=cfg.ray_address, workers=cfg.workers)
    if cfg.retrain:
        team_cfg.seed, team_cfg.device, team_cfg.output_dir = int(cfg.seed), cfg.device, str(out / "train" / "team")
        print("== retrain: the QMIX team")
        train_team(team_cfg)
        team = str(out / "train" / "team" / "best.safetensors")
        learned = sorted({(c.adversary, c.key.victim) for c in grid.cells if c.adversary is not None})
        adversaries = train_adversaries(grid, team, learned, out / "train", **training)
    given = {k: [cfg[k]] for k in grid.adversaries if cfg.get(k)}
    if cfg.train_missing:  # the learned adversaries the grid needs that nobody shipped or gave
        adversaries = train_adversaries(grid, team, missing_adversaries(grid, team, given), out / "train", **training)
    for label, paths in given.items():
        adversaries.setdefault(label, []).extend(paths)
    results = run_grid(grid, team, out, adversaries=adversaries, **run)
    command = " ".join(["python recipes/paper.py"] + sys.argv[1:])
    result = write_report(results, grid.report, out, command=command, stream=REPORT_STREAM, device=cfg.device,
                          threads=int(cfg.threads), wall_s=time.perf_counter() - start, figures=bool(cfg.figures),
                          partial=bool(cfg.sections), config=OmegaConf.to_container(cfg, resolve=True))
    print(f"\nwrote {out / 'REPORT.md'} and {out / 'results.json'} in {result['meta']['wall_s'] / 60:.1f} min")
    return result


@hydra.main(config_path="config", config_name="paper", version_base=None)
def main(cfg: DictConfig) -> None:
    paper(cfg)


if __name__ == "__main__":
    sys.exit(main())
