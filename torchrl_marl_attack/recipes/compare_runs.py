"""One table across finished grid runs of the same cells (the defence x attack table).

    python recipes/compare_runs.py 'runs={undefended: outputs/defences/undefended, ATLA: outputs/defences/robust}' \
        output=outputs/defences/REPORT.md

A Hydra front over :func:`torchrl_marl_attack.experiments.compare_runs`.
"""

from __future__ import annotations

import shlex
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from torchrl_marl_attack.experiments import compare_runs
from torchrl_marl_attack.experiments.compare import compare_page_of_config
from torchrl_marl_attack.utils import atomic_write


@hydra.main(config_path="config", config_name="compare_runs", version_base=None)
def main(cfg: DictConfig) -> None:
    if cfg.output:  # a page: its header names this command, so that it can be rendered again from the same runs
        command = "tma compare-runs " + " ".join(shlex.quote(o) for o in HydraConfig.get().overrides.task)
        table = compare_page_of_config(cfg, command)
        atomic_write(cfg.output, lambda tmp: Path(tmp).write_text(table))
        print(f"wrote {cfg.output}")
    else:
        runs = OmegaConf.to_container(cfg.runs, resolve=True) if cfg.runs is not None else {}
        table = compare_runs(runs, metric=cfg.metric, title=cfg.title)
    print(table)


if __name__ == "__main__":
    sys.exit(main())
