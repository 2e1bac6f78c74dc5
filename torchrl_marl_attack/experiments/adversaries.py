"""Training the learned adversaries a grid needs, by the recipe the grid declares for each of them.

A grid's learned target (``adversaries: {owr: {policy: owr, train: [...]}}``) names the overrides of
``train_adversary.yaml`` that made its shipped checkpoint; :func:`train_adversaries` runs that recipe against
a given team for each (label, victim) asked, so that the paper recipe's ``retrain`` / ``train_missing`` and the
across-teams recipe's ``train_missing`` train them the same way::

    from torchrl_marl_attack.experiments import Grid, train_adversaries
    trained = train_adversaries(grid, "runs/my_team.safetensors", [("owr", 0)], "outputs/adversaries",
                                select_episodes=1000)              # doctest: +SKIP
    trained["owr"]                                                 # doctest: +SKIP
    ['outputs/adversaries/owr_v0/selected.safetensors']
"""

from __future__ import annotations

from pathlib import Path

from torchrl_marl_attack.experiments.cell import positive_int
from torchrl_marl_attack.experiments.config import compose_config
from torchrl_marl_attack.experiments.grid import Grid

__all__ = ["train_adversaries"]

SELECTED = "selected.safetensors"


def train_adversaries(grid: Grid, team, wanted, output_dir, *, seed: int = 0, device: str = "cpu",
                      overrides=(), defence: dict | None = None, select_episodes: int | None = None,
                      threads: int | None = None) -> dict[str, list[str]]:
    """Trains adversary ``label`` for ``victim`` against ``team``, for each ``(label, victim)`` of ``wanted``.

    Each run is ``train_adversary.yaml`` with the grid's ``train`` overrides of that label, then ``overrides``,
    in ``output_dir/<label>_v<victim>/`` (a killed run resumes from its ``last.pt``; a finished one is not
    trained again). ``defence``: train against the team behind it (an adaptive adversary), and select behind it.

    Returns label -> one checkpoint per victim (what :func:`~torchrl_marl_attack.experiments.run_grid` takes as
    ``adversaries``): with ``select_episodes``, the one of ``best.safetensors`` / ``final.safetensors`` that
    :func:`~torchrl_marl_attack.selection.select_checkpoint` chooses on that many battles of the ``select``
    stream, written as ``selected.safetensors`` with the selection in its metadata (reused when it exists);
    without, ``best.safetensors`` (the in-run best on the ``eval`` stream).
    """
    from torchrl_marl_attack.recipes import config_dir
    from torchrl_marl_attack.selection import select_checkpoint
    from torchrl_marl_attack.training import train_adversary

    if select_episodes is not None:
        positive_int(select_episodes, "select_episodes")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"the adversaries' training seed must be an integer >= 0, got {seed!r}")
    unknown = sorted({label for label, _ in wanted} - set(grid.adversaries))
    if unknown:
        raise ValueError(f"adversaries {unknown} are not learned targets of the grid; it has {sorted(grid.adversaries)}")
    configs = []
    for label, victim in wanted:  # every config composed (and so checked) before the first run trains
        cfg = compose_config(config_dir(), "train_adversary", [*grid.adversaries[label].train, *overrides])
        cfg.team, cfg.victim, cfg.seed, cfg.device = str(team), int(victim), seed, device
        if threads is not None:
            cfg.threads = int(threads)
        if defence is not None:
            cfg.defence = defence
        cfg.output_dir = str(Path(output_dir) / f"{label}_v{victim}")
        configs.append((label, victim, cfg))
    paths: dict[str, list[str]] = {}
    for label, victim, cfg in configs:
        folder = Path(cfg.output_dir)
        chosen = folder / (SELECTED if select_episodes else "best.safetensors")
        if not (select_episodes and chosen.exists()):
            print(f"== train the {label.upper()} adversary for victim {victim} against {team} in {folder}", flush=True)
            train_adversary(cfg)
            if select_episodes:
                candidates = [str(folder / name) for name in ("best.safetensors", "final.safetensors")
                              if (folder / name).exists()]
                selection = select_checkpoint(candidates, "adversary", output=chosen, team=str(team),
                                              episodes=int(select_episodes), device=device, defence=defence)
                print(f"   chosen on {select_episodes} select battles: {selection.chosen}", flush=True)
        paths.setdefault(label, []).append(str(chosen))
    return paths
