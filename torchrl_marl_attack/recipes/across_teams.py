"""The paper's key cells for several trained teams, and statistics across them (median, IQM, bootstrap intervals).

    tma across-teams                                             # the shipped team alone (config: across_teams.yaml)
    tma across-teams 'teams={shipped: {team: pretrained:qmix_2s3z, owr: pretrained:owr_2s3z},
        seed3: {team: runs/seed3.safetensors, owr: runs/owr_seed3.safetensors}}' page=docs/results/across-teams.md
    tma across-teams 'teams={mine: {team: runs/mine.safetensors}}' train_missing=true   # its OWR trained first

A composition of library pieces: the grid of ``recipes/config/grid/across_teams.yaml`` (clean, victim absent, LW
and OWR direct control, d-JSMA+LW and d-JSMA+OWR at the paper's settings, d-JSMA+OWR at per-step L1 caps),
:func:`~torchrl_marl_attack.experiments.run_team_grid` (every team checked before any battle, each team's cells
resumable in ``output_dir/teams/<label>/``, per-battle records beside them) and
:func:`~torchrl_marl_attack.experiments.write_across_teams` (``across_teams.json``, ``ACROSS_TEAMS.md``, the
marl-eval export), and each team's own ``REPORT.md`` / ``results.json`` in its folder (for ``tma leaderboard``).
Every team plays the same battles: seed ``seed`` of the ``report`` stream.

Every team is attacked by an OWR trained against it (a team without ``owr`` is refused, as the shipped team's
OWR against another team would be a transfer attack): give it, or ``train_missing=true`` trains it first by the
grid's recipe (``grid.adversaries.owr.train``, the recipe of the shipped per-team OWRs) in
``output_dir/teams/<label>/train/``, chosen between its best and final checkpoints by
:func:`~torchrl_marl_attack.selection.select_checkpoint` (:func:`~torchrl_marl_attack.experiments.train_adversaries`).
"""

from __future__ import annotations

import shlex
import sys
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from torchrl_marl_attack.experiments import (Grid, check_report, run_team_grid, train_adversaries, write_across_teams,
                                          write_report)
from torchrl_marl_attack.experiments.teams import check_teams
from torchrl_marl_attack.teams import team_source

REPORT_STREAM = "report"
#: the default team axis: the shipped team and its shipped OWR
SHIPPED = {"shipped": {"team": "pretrained:qmix_2s3z", "owr": "pretrained:owr_2s3z"}}


def across_teams_run(cfg: DictConfig) -> dict:
    start = time.perf_counter()
    teams = OmegaConf.to_container(cfg.teams, resolve=True) if cfg.get("teams") is not None else SHIPPED
    if not isinstance(teams, dict) or not teams:
        raise ValueError(f"teams must map a label to {{team: <checkpoint>, owr: <adversary>}}, got {teams!r}")
    bad = {label: t for label, t in teams.items() if not isinstance(t, dict) or "team" not in t
           or sorted(set(t) - {"team", "owr"})}
    if bad:
        raise ValueError(f"teams {sorted(bad)}: each entry is {{team: <checkpoint or pretrained:NAME>, owr: <its OWR "
                         f"adversary for victim {cfg.victim}>}}, got {bad}")
    labels = list(teams)
    paths = [teams[x]["team"] for x in labels]
    first = team_source(paths[0])
    grid = Grid.from_dict(OmegaConf.to_container(cfg.grid, resolve=True), n_agents=first.n_agents())
    check_report(grid, grid.report)
    defence = OmegaConf.to_container(cfg.defence, resolve=True) if cfg.get("defence") else None
    adversaries = {x: {"owr": teams[x]["owr"]} for x in labels if teams[x].get("owr")}
    lacking = [x for x in labels if x not in adversaries]
    if lacking and not cfg.get("train_missing"):
        raise ValueError(f"teams {lacking} have no owr: every team is attacked by an OWR trained against it. Give it "
                         f"(teams.{lacking[0]}.owr=<adversary checkpoint for victim {cfg.victim}>) or set "
                         f"train_missing=true to train it first by the grid's recipe "
                         f"({' '.join(grid.adversaries['owr'].train) or 'train_adversary.yaml'}; about 10 min per team "
                         "on a CPU core for 2s3z)")
    if lacking:  # the team list is checked before any training (each training is minutes)
        check_teams(paths, labels)
        for x in lacking:
            trained = train_adversaries(grid, teams[x]["team"], [("owr", int(cfg.victim))],
                                        Path(cfg.output_dir) / "teams" / x / "train", seed=cfg.adversary_seed,
                                        device=cfg.device, threads=int(cfg.threads), defence=defence,
                                        select_episodes=cfg.select_episodes)
            adversaries[x] = {"owr": trained["owr"][0]}
    results = run_team_grid(grid, paths, Path(cfg.output_dir), labels=labels, adversaries=adversaries,
                            device=cfg.device, threads=int(cfg.threads), stream=REPORT_STREAM, launcher=cfg.launcher,
                            ray_address=cfg.ray_address, workers=cfg.get("workers"),
                            defence=defence)
    command = "tma across-teams " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    for label, r in results.teams.items():  # each team's own report and results.json (the leaderboard reads them)
        write_report(r, grid.report, Path(cfg.output_dir) / "teams" / label, command=f"{command}  # team {label}",
                     stream=REPORT_STREAM, device=cfg.device, threads=int(cfg.threads), figures=False)
    note = Path(cfg.note_file).read_text().strip() if cfg.get("note_file") else cfg.get("note")
    data = write_across_teams(results, cfg.output_dir, command=command, reps=int(cfg.bootstrap), page=cfg.page,
                              note=note, figure=bool(cfg.get("figure", True)))
    print(f"\nwrote {Path(cfg.output_dir) / 'ACROSS_TEAMS.md'} in {(time.perf_counter() - start) / 60:.1f} min")
    return data


@hydra.main(config_path="config", config_name="across_teams", version_base=None)
def main(cfg: DictConfig) -> None:
    across_teams_run(cfg)


if __name__ == "__main__":
    sys.exit(main())
