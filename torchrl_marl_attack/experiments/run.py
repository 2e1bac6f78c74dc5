"""Running a :class:`~torchrl_marl_attack.experiments.Grid`: checks first, resume, launchers, progress.

:func:`run_grid` checks every cell, the team and each adversary before the first
battle, then runs the cells that are not finished yet, in-process (``launcher="local"``)
or as Ray tasks (``launcher="ray"``), each writing ``cells/<key path>/results.json``
and then ``cell.json`` (its signature) into the output folder, atomically. A cell is
reused only if its ``cell.json`` equals the signature it would have now: its attack
spec, battles, seed and stream, device, and the SHA-256 of the team and adversary
files; two cells with one signature (the same attack under two names) run once.

A cell whose learned target has no adversary for its victim (none given, none shipped)
is *not run*, with the reason, in :attr:`GridResults.not_run`; the report shows it as
such, never as a silently missing row.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from torchrl_marl_attack.attacks import make_crafter
from torchrl_marl_attack.attacks.access import access_mode
from torchrl_marl_attack.attacks.spec import AttackSpec
from torchrl_marl_attack.attacks.timing import check_learned_budget
from torchrl_marl_attack.defences.defence import Defence
from torchrl_marl_attack.experiments.cell import evaluate_attack, positive_int
from torchrl_marl_attack.envs.tasks import observation_bounds
from torchrl_marl_attack.experiments.grid import Cell, CellKey, Grid
from torchrl_marl_attack.attacks.build import check_team_access
from torchrl_marl_attack.pretrained import (
    adversary_budget,
    load_adversary,
    pretrained_adversary_path,
    read_adversary_metadata,
    resolve_adversary_path,
    shipped_adversary_name,
    env_for_team,
)
from torchrl_marl_attack.teams.resolve import TeamSource, team_source
from torchrl_marl_attack.seeding import check_stream
from torchrl_marl_attack.utils import atomic_json, atomic_write

__all__ = ["GridResults", "MissingCellError", "run_grid", "read_battle_records", "write_battle_records", "check_battle_records", "BATTLES_FILE", "default_workers", "missing_adversaries", "LAUNCHERS", "REPORT_FIELDS", "ATTACK_REPORT_FIELDS"]

LAUNCHERS = ("local", "ray")
#: summary fields a reused cell must have; a cell finished by an older version without them runs again
REPORT_FIELDS = ("win_rate", "mean_return", "survival_rate")
#: and, for cells with an observation attack, these (added in 0.3)
ATTACK_REPORT_FIELDS = ("mean_l1_changed", "changed_rate")


class MissingCellError(LookupError):
    """A table or claim asked for a cell the grid does not have."""


@dataclass
class GridResults:
    """The summaries of a finished grid, by key; the cells not run and why; what ran now."""

    grid: Grid
    summaries: dict[CellKey, dict]
    not_run: dict[CellKey, str] = field(default_factory=dict)
    team: str = ""
    adversaries: dict = field(default_factory=dict)  # adversary_key(cell): (label, victim) -> checkpoint path
    cells_run: int = 0
    cells_reused: int = 0
    defence: dict | None = None  # the Defence every cell ran behind (its dict), or None
    team_source: TeamSource | None = None  # the team as given (teams.resolve), for the report

    def find(self, section: str, victim: int | None = None, seed: int | None = None, **labels) -> list[tuple]:
        """(key, summary or None) of every grid cell matching, in grid order (None: not run)."""
        keys = [c.key for c in self.grid.select(section, victim, seed, **labels)]
        return [(k, self.summaries.get(k)) for k in keys]

    def get(self, section: str, victim: int | None = None, seed: int | None = None, **labels) -> dict | None:
        """The one matching cell's summary (None if it was not run); a MissingCellError if the grid has none
        or several (name every axis, and the victim and seed where the grid has several)."""
        victim = self.grid.victims[0] if victim is None and len(self.grid.victims) == 1 else victim
        seed = self.grid.seeds[0] if seed is None and len(self.grid.seeds) == 1 else seed
        found = self.find(section, victim, seed, **labels)
        if len(found) != 1:
            what = dict(section=section, victim=victim, seed=seed, **labels)
            raise MissingCellError(f"{len(found)} cells match {what} in the grid (need exactly one); "
                                   f"sections: {list(self.grid.sections)}")
        return found[0][1]

    def to_dict(self) -> dict:
        return {"cells": [{"key": k.to_dict(), "path": k.path, "summary": s} for k, s in self.summaries.items()],
                "not_run": [{"key": k.to_dict(), "path": k.path, "why": why} for k, why in self.not_run.items()]}


@functools.lru_cache(maxsize=None)
def _digest(path: str | None, mtime_ns: int) -> str | None:
    if path is None:
        return None
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def file_digest(path: str | None) -> str | None:
    """SHA-256 of a checkpoint (cached by path and modification time): a retrained file invalidates its cells."""
    return None if path is None else _digest(path, Path(path).stat().st_mtime_ns)


def signature(cell: Cell, team, adversary: str | None, *, stream: str, device: str,
              defence: Defence | None = None) -> dict:
    """What a cell's summary depends on; its ``cell.json``. The key is not part of it (the same attack under
    two names is one computation). A defended team's cells add the defence and its detector's digest.
    ``team``: a checkpoint path, or a :class:`~torchrl_marl_attack.teams.TeamSource` (its label and the
    digest of its weights)."""
    spec = cell.spec.to_dict()
    spec["adversary"] = adversary
    if isinstance(team, TeamSource):
        team_name, team_sha = (team.path, file_digest(team.path)) if team.form == "checkpoint" else \
            (team.label, team.digest())
    else:
        team_name, team_sha = team, file_digest(team)
    sig = {"spec": spec, "episodes": int(cell.episodes), "team": team_name, "team_sha256": team_sha,
           "adversary_sha256": file_digest(adversary), "stream": stream, "device": str(device)}
    if cell.spec.threat == "perturb":  # a retrained file the access mode reads (a surrogate) invalidates its cells
        for name, path in access_mode(cell.spec.access, cell.spec.access_options).checkpoints().items():
            sig[f"{name}_sha256"] = file_digest(path)
    if defence is not None:
        sig["defence"], sig["detector_sha256"] = defence.to_dict(), file_digest(defence.path())
    return sig


def _finished(folder: Path, sig: dict) -> dict | None:
    done, results = folder / "cell.json", folder / "results.json"
    if done.exists() and results.exists() and json.loads(done.read_text()) == sig:
        summary = json.loads(results.read_text())
        needed = (REPORT_FIELDS if summary.get("task", {}).get("has_win", True) else ("mean_return",))
        needed += ATTACK_REPORT_FIELDS if summary.get("attack") == "perturb" else ()
        if all(k in summary for k in needed):
            return summary
    return None


#: a cell's per-battle records (:meth:`~torchrl_marl_attack.evaluation.EvaluationResult.battle_records`), beside
#: its ``results.json``: numpy's ``.npz`` (columns by name; no pickle: ``np.load(..., allow_pickle=False)``)
BATTLES_FILE = "battles.npz"


def write_battle_records(records: dict, path) -> None:
    """``records`` (name -> numpy array) as an ``.npz``, atomically."""
    import numpy as np

    def write(tmp):
        with open(tmp, "wb") as f:  # a file object: numpy adds no suffix
            np.savez(f, **records)

    atomic_write(path, write)


def read_battle_records(path) -> dict:
    """A cell's ``battles.npz`` as name -> numpy array (never unpickling: ``allow_pickle=False``)."""
    import numpy as np

    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def check_battle_records(records: dict, summary: dict, where="cell") -> None:
    """Raises a ValueError naming the fields where ``summary`` is not what ``records`` give (a records file that
    does not belong to its summary, or was changed); the summary's other fields (settings, histogram) are not read."""
    from torchrl_marl_attack.evaluation.evaluate import EvaluationResult

    again = json.loads(json.dumps(EvaluationResult.from_battle_records(records).summary()))
    differ = sorted(k for k in again if summary.get(k) != again[k])
    if differ:
        raise ValueError(f"{where}: its battle records do not give its summary ({', '.join(differ[:6])} differ); "
                         f"run the cell again (delete its folder) rather than mix two runs")


def run_cell_task(task: dict) -> dict:
    """One cell (a plain-data task, so that a Ray worker can run it): evaluate, then write every folder of it.

    ``task``: ``spec`` (dict), ``team``, ``episodes``, ``seed``, ``stream``, ``device``, ``threads``,
    ``signature`` and ``folders`` (the cells with this signature). Returns the summary.
    """
    summary, records = evaluate_attack(AttackSpec.from_dict(task["spec"]), task["team"], episodes=task["episodes"],
                                       seed=task["seed"], stream=task["stream"], device=task["device"],
                                       threads=task["threads"], defence=task.get("defence"), return_records=True)
    summary = json.loads(json.dumps(summary))  # as a reused cell reads it back: one form, fresh or not
    for folder in task["folders"]:
        write_battle_records(records, Path(folder) / BATTLES_FILE)  # the summary's records, before it
        atomic_json(summary, Path(folder) / "results.json")
        atomic_json(task["signature"], Path(folder) / "cell.json")  # after results.json: a kill in between reruns it
    return summary


def _resolve_adversary(grid: Grid, cell: Cell, map_name: str, overrides: dict) -> tuple[str | None, str | None]:
    """(checkpoint path, None) for a cell's learned target, or (None, why it cannot run)."""
    if cell.adversary is None:
        return (resolve_adversary_path(cell.spec.adversary) if cell.spec.adversary else None), None
    ref = grid.adversaries[cell.adversary]
    victim = cell.key.victim
    given = overrides.get(cell.adversary) or ref.checkpoint
    given = [given] if isinstance(given, str) else list(given or [])
    subset = sorted(cell.spec.victims or [victim])
    for checkpoint in given:  # each for the victim (a joint one: the subset) its metadata names
        path = resolve_adversary_path(checkpoint)
        meta = read_adversary_metadata(path)
        if sorted(meta.get("victims", [meta["victim"]])) == subset:
            return path, None
    if len(subset) > 1:  # no joint checkpoint of the subset: each victim's own shipped adversary
        unshipped = [v for v in subset if not (ref.shipped and shipped_adversary_name(ref.shipped, map_name, v))]
        if not unshipped:
            return None, None
        return None, (f"no {cell.adversary} adversary for victims {subset}: no joint checkpoint given for them"
                      + (f" ({given} are for other victims)" if given else "")
                      + f" and none shipped for victim(s) {unshipped}; train one: python recipes/train_adversary.py "
                      + f"victims=[{','.join(map(str, subset))}] ...")
    name = shipped_adversary_name(ref.shipped, map_name, victim) if ref.shipped else None
    if name is not None:
        return pretrained_adversary_path(name), None
    return None, (f"no {cell.adversary} adversary for victim {victim}: none given"
                  + (f" for it ({given} is for another victim)" if given else "")
                  + (f", none shipped as {ref.shipped}_{map_name}_v{victim}" if ref.shipped else "")
                  + f"; train one: python recipes/train_adversary.py victim={victim} ...")


def adversary_key(cell: Cell) -> tuple:
    """The cell's key of :attr:`GridResults.adversaries`: (label, victim), or (label, ``"0+1"``) for a joint
    adversary of several victims (cells of several victims with each one's shipped adversary have none)."""
    victims = cell.spec.victims
    return (cell.adversary, cell.key.victim if not victims else "+".join(map(str, victims)))


def missing_adversaries(grid: Grid, team: str, adversaries: dict | None = None) -> list[tuple[str, int]]:
    """The (label, victim) of every learned target the grid needs with no adversary given or shipped."""
    map_name = team_source(team).metadata["map"]
    overrides = {k: v for k, v in (adversaries or {}).items() if v}
    return sorted({(c.adversary, c.key.victim) for c in grid.cells if c.adversary is not None
                   and _resolve_adversary(grid, c, map_name, overrides)[1] is not None})


def run_grid(grid: Grid, team, output_dir, *, task=None, device="cpu", threads: int = 2, stream: str = "report",
             launcher: str = "local", ray_address: str | None = None, adversaries: dict | None = None,
             defence=None, progress: bool = True, workers: int | None = 1) -> GridResults:
    """Runs every cell of ``grid`` not finished yet in ``output_dir``; returns all summaries.

    Args:
        team: any form of ``team=`` (:mod:`torchrl_marl_attack.teams.resolve`): a checkpoint (path or
            ``pretrained:NAME``), ``{factory, weights, task}``, or in Python a policy module (with ``task``)
            or a :class:`~torchrl_marl_attack.teams.TeamProtocol` (these two run in this process only:
            ``workers=1``, ``launcher="local"``).
        task: the task of a team given as a module (see :func:`~torchrl_marl_attack.experiments.evaluate_attack`).
        device, threads, stream: of every cell (``threads``: torch's CPU threads, in each Ray task too).
        launcher: ``"local"`` (in this process) or ``"ray"`` (a Ray task per cell; ``ray_address`` reaches a
            cluster, None starts or joins a local Ray). Both run the same function on the same data.
        workers: with ``launcher="local"``, cells run in this many processes at once (1: in this process;
            None: :func:`default_workers`, this machine's CPUs over ``threads``).
            On a CPU, two one-thread processes measured faster than one two-thread process (the crafters'
            many small ops hardly use a second thread); no cell's battles or numbers change.
        adversaries: label -> checkpoint (or a list of them, each for the victim it was trained for),
            overriding the grid's ``checkpoint`` of that label.
        defence: a :class:`~torchrl_marl_attack.defences.Defence` (or its dict) that the team runs in every
            cell (a detector and its quarantine); part of every cell's signature.
    """
    if launcher not in LAUNCHERS:
        raise ValueError(f"unknown launcher {launcher!r}; choose one of {list(LAUNCHERS)}")
    if launcher == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ImportError("launcher='ray' needs Ray: pip install -e '.[ray]'") from None
    stream = check_stream(stream)
    threads = positive_int(threads, "threads")
    if workers is None:
        workers = default_workers(threads, device) if launcher == "local" else 1
    workers = positive_int(workers, "workers")
    if workers > 1 and launcher != "local":
        raise ValueError(f"workers={workers} is for launcher='local' (processes on this machine); launcher "
                         f"{launcher!r} schedules its own (Ray: one task per cell, {threads} CPU(s) each)")
    defence = Defence.from_dict(defence)
    overrides = {k: v for k, v in (adversaries or {}).items() if v}
    unknown = [k for k in overrides if k not in grid.adversaries]
    if unknown:
        raise ValueError(f"adversary override(s) {unknown} name no adversary of the grid; its adversaries: "
                         f"{sorted(grid.adversaries)}")
    out = Path(output_dir)
    source = team_source(team, task=task)
    if source.data is None and (workers > 1 or launcher != "local"):
        raise ValueError(f"team {source.label!r} is a Python object, which runs in this process only "
                         f"(workers=1, launcher='local'); give it as {{factory, weights, task}} to run cells in "
                         f"other processes (workers={workers}, launcher={launcher!r})")
    team_path = source.path if source.form == "checkpoint" else source.label
    meta = source.metadata
    map_name = meta["map"]

    # ---- every check before the first battle: team, adversaries (map, sizes, victim), crafters
    env = env_for_team(meta, num_envs=1)
    team_net = source.load(env=env)
    if defence is not None:  # a detector of another map or team size: refused before any battle
        defence.build(env)
    paths, not_run, loaded = {}, {}, {}
    for cell in grid.cells:
        path, why = _resolve_adversary(grid, cell, map_name, overrides)
        if cell.spec.aware is not None and defence is None:
            why = (f"aware={cell.spec.aware} is an attacker who knows the team's detector; this grid runs without a "
                   f"defence (defence={{detector: ..., quarantine: ...}})")
        if why is None and cell.spec.target in ("qmix_worst", "qmix_worst_joint") and team_net.mixer is None:
            why = f"target {cell.spec.target!r} needs the team's mixer; team {source.label!r} has none"
        if why is not None:
            not_run[cell.key] = why
            continue
        paths[cell.key] = path
        if path is not None and path not in loaded:
            loaded[path] = load_adversary(path, env=env)
        if path is not None and sorted(loaded[path].victims) != sorted(cell.spec.victims or [cell.key.victim]):
            raise ValueError(f"cell {cell.key}: adversary {path} was trained for victim(s) {loaded[path].victims}, "
                             f"not {cell.spec.victims or [cell.key.victim]}")
        if cell.spec.timing == "learned":  # an adversary trained under another budget (or none): before any battle
            try:
                check_learned_budget(adversary_budget(loaded[path].metadata) if path else None,
                                     float(cell.spec.timing_options["fraction"]), path or "the shipped one")
            except ValueError as e:
                raise ValueError(f"cell {cell.key}: {e}") from None
        if cell.spec.crafter is not None:
            make_crafter(cell.spec.crafter, layout=env.layout, bounds=observation_bounds(env), **cell.spec.crafter_options)
            check_team_access(cell.spec, team_net)
            # e.g. a transfer attack's surrogate of another map or size: refused before any battle
            access_mode(cell.spec.access, cell.spec.access_options).check_env(team_net, env)
    adversary_paths = {adversary_key(c): paths[c.key] for c in grid.cells if c.adversary is not None
                       and c.key in paths and not (c.spec.victims and paths[c.key] is None)}

    # ---- resume: finished cells are read back; the others grouped by signature
    summaries, tasks = {}, {}
    for cell in grid.cells:
        if cell.key in not_run:
            continue
        sig = signature(cell, source, paths[cell.key], stream=stream, device=device, defence=defence)
        folder = out / "cells" / cell.key.path
        done = _finished(folder, sig)
        if done is not None:
            summaries[cell.key] = done
            continue
        h = json.dumps(sig, sort_keys=True)
        if h not in tasks:
            tasks[h] = {"spec": sig["spec"], "team": (source.path if source.form == "checkpoint" else
                                                      source.data if source.data is not None else source.obj),
                        "episodes": cell.episodes, "seed": cell.key.seed,
                        "stream": stream, "device": str(device), "threads": threads, "signature": sig,
                        "defence": None if defence is None else defence.to_dict(),
                        "folders": [], "keys": [], "kind": (cell.spec.threat, cell.spec.crafter)}
        tasks[h]["folders"].append(str(folder))
        tasks[h]["keys"].append(cell.key)
    reused = len(summaries)
    todo = list(tasks.values())
    if progress:
        print(f"grid: {len(grid.cells)} cells, {reused} finished earlier, {len(todo)} to run"
              + (f", {len(not_run)} not run (the report says why)" if not_run else "") + f"; launcher {launcher}"
              + (f", {workers} processes" if workers > 1 else ""), flush=True)
    if launcher == "ray":
        runs = _run_ray(todo, progress, ray_address)
    elif workers > 1 and len(todo) > 1:
        runs = _run_processes(todo, progress, workers)
    else:
        runs = _run_local(todo, progress)
    for task, summary in runs:
        for key in task["keys"]:
            summaries[key] = summary
    ordered = {c.key: summaries[c.key] for c in grid.cells if c.key in summaries}
    return GridResults(grid, ordered, {k: not_run[k] for k in sorted(not_run)}, team_path, adversary_paths,
                       cells_run=len(todo), cells_reused=reused,
                       defence=None if defence is None else defence.to_dict(), team_source=source)


def default_workers(threads: int, device="cpu", cap: int = 8) -> int:
    """Worker processes for a grid on this machine: its usable CPUs over ``threads`` each (at most ``cap``),
    one on a GPU (one process owns the device).

        >>> default_workers(1, "cuda")
        1
    """
    if str(device) != "cpu":
        return 1
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        cpus = os.cpu_count() or 1
    return max(1, min(cap, cpus // positive_int(threads, "threads")))


def _line(k: int, n: int, task: dict, summary: dict, start: float, left_s: float | None) -> str:
    names = ", ".join(str(key) for key in task["keys"])
    left = "" if left_s is None else f", about {left_s / 60:.1f} min left"
    win = f"win {summary['win_rate']:.1%}, " if "win_rate" in summary else ""
    return (f"[{k}/{n}] {names}: {task['episodes']} battles, {win}reward "
            f"{summary['mean_return']:.2f}; elapsed {(time.perf_counter() - start) / 60:.1f} min{left}")


def _time_left(per_battle: dict, tasks: list[dict], parallel: int = 1) -> float:
    """Seconds the ``tasks`` still need, from the seconds per battle of each kind of cell so far."""
    known = {kd: sum(v) / len(v) for kd, v in per_battle.items()}
    guess = max(known.values(), default=0.0)  # a kind not seen yet: as slow as the slowest so far
    return sum(t["episodes"] * known.get(t["kind"], guess) for t in tasks) / parallel


def _run_local(tasks: list[dict], progress: bool):
    """The tasks one after the other, with the time left (seconds per battle by kind of cell so far)."""
    start, per_battle = time.perf_counter(), {}
    for k, task in enumerate(tasks, 1):
        t0 = time.perf_counter()
        summary = run_cell_task(task)
        per_battle.setdefault(task["kind"], []).append((time.perf_counter() - t0) / task["episodes"])
        if progress:
            print(_line(k, len(tasks), task, summary, start, _time_left(per_battle, tasks[k:])), flush=True)
        yield task, summary


def _share_registries(maps: dict, units: dict) -> None:
    """A worker process's start: the maps and unit types registered in the parent (a user's own map, for
    example) registered here too; a spawned process has only the built-in ones."""
    from torchrl_marl_attack.envs.maps import register_map
    from torchrl_marl_attack.envs.units import register_unit_type

    for unit in units.values():
        register_unit_type(unit, overwrite=True)
    for spec in maps.values():
        register_map(spec, overwrite=True)


def _timed_cell_task(task: dict) -> tuple[dict, float]:
    t0 = time.perf_counter()
    return run_cell_task(task), time.perf_counter() - t0


def _run_processes(tasks: list[dict], progress: bool, workers: int):
    """The tasks in ``workers`` processes of this machine (the standard library's process pool, started
    fresh with ``spawn``: no state of this process leaks into a cell), results as they finish."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    from torchrl_marl_attack.envs.maps import MAPS
    from torchrl_marl_attack.envs.units import UNIT_TYPES

    start, per_battle = time.perf_counter(), {}
    with ProcessPoolExecutor(max_workers=min(workers, len(tasks)), mp_context=multiprocessing.get_context("spawn"),
                             initializer=_share_registries, initargs=(dict(MAPS), dict(UNIT_TYPES))) as pool:
        pending = {pool.submit(_timed_cell_task, {k: v for k, v in task.items() if k != "keys"}): i
                   for i, task in enumerate(tasks)}
        try:
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in finished:
                    i = pending.pop(future)
                    summary, seconds = future.result()
                    per_battle.setdefault(tasks[i]["kind"], []).append(seconds / tasks[i]["episodes"])
                    if progress:
                        left = _time_left(per_battle, [tasks[j] for j in sorted(pending.values())],
                                          min(workers, len(pending)) or 1)
                        print(_line(len(tasks) - len(pending), len(tasks), tasks[i], summary, start, left), flush=True)
                    yield tasks[i], summary
        except BaseException:
            for future in pending:  # a failed cell (or Ctrl-C): the cells not started are not started
                future.cancel()
            raise


def _run_ray(tasks: list[dict], progress: bool, address: str | None):
    """A Ray task per cell (each asks for ``threads`` CPUs), results as they finish; Ray is only imported here."""
    import ray

    if not tasks:
        return
    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=False)  # None: start or join a local Ray
    remote = ray.remote(run_cell_task)
    start = time.perf_counter()
    pending = {remote.options(num_cpus=task["threads"]).remote({k: v for k, v in task.items() if k != "keys"}): task
               for task in tasks}
    done_count = 0
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        task = pending.pop(ready[0])
        summary = ray.get(ready[0])
        done_count += 1
        if progress:
            print(_line(done_count, len(tasks), task, summary, start, None), flush=True)
        yield task, summary
