"""This checkout against an earlier release, back to back on one machine: the paper grid and team training.

The speed goals of the project are ratios to version 0.2 (commit ``ab79270``): ``make paper`` in at
most half its wall time, team training at least 1.6x its env-steps/s. A figure of 0.2 measured on
another day or machine is not a ratio, so this script extracts the release (``git archive``) into a
temporary folder and runs the same command in both trees, one after the other, in fresh output
folders (nothing reused), each with its own package on ``PYTHONPATH`` (checked: the run reports the
``torchrl_marl_attack`` it imported). The same installed dependencies serve both (0.2 pins the same
torch, torchrl, tensordict and vmas).

Tasks::

    # the paper grid (recipes/paper.py, its own defaults: every cell of Tables 1-2, the sweeps)
    python benchmarks/versus_release.py --task paper --checkout-set 'victims_all=[0]'   # 0.2's cells; 40-60 min here
    python benchmarks/versus_release.py --task paper --config-name paper_quick --checkout-set 'victims_all=[0]'

(``victims_all=[0]``: today's paper grid adds a per-victim table, victims 1-4 beyond 0.2's cells; its
victim-0 cells are Table 1's and 2's, run once.)
    # team training: recipes/train_team.py for --steps env steps (collection, updates, evaluations)
    python benchmarks/versus_release.py --task train --steps 100000

For ``paper`` it also prints the wall time per kind of cell (Table 1 by threat, Table 2 by crafter,
the sweeps, the continuous-feature run), summed from every cell's ``results.json``. ``--order``
picks which tree runs first; ``--repeat 2`` alternates them. ``--json`` prints the figures as one
JSON object. Each run's stdout goes to ``<workdir>/<label>.log``.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RELEASE = "ab79270"  # version 0.2.0 (no tags in this repository)


def extract(rev: str, into: str) -> str:
    """The tree of ``rev`` (``git archive``) under ``into``; refuses an unknown revision."""
    try:
        data = subprocess.run(["git", "-C", ROOT, "archive", "--format=tar", rev], check=True,
                              capture_output=True).stdout
    except subprocess.CalledProcessError as e:
        raise SystemExit(f"revision {rev!r}: {e.stderr.decode().strip()}") from None
    folder = os.path.join(into, f"release-{rev}")
    with tarfile.open(fileobj=BytesIO(data)) as tar:
        tar.extractall(folder, filter="data")
    return folder


def command(task: str, args, out: str, label: str) -> list[str]:
    extra = [*args.set, *(args.checkout_set if label.startswith("checkout") else [])]
    threads = [] if args.threads is None else [f"threads={args.threads}"]  # None: each tree's own default
    if task == "paper":
        cmd = ["recipes/paper.py"] + (["--config-name", args.config_name] if args.config_name else [])
        return cmd + [f"output_dir={out}", *threads, *extra]
    return ["recipes/train_team.py", f"total_steps={args.steps}", f"output_dir={out}", *threads, "resume=false", *extra]


def run(tree: str, label: str, task: str, args, workdir: str) -> dict:
    """Runs ``task`` in ``tree`` with that tree's package first on the path; its wall time and figures."""
    out = os.path.join(workdir, label)
    env = {**os.environ, "PYTHONPATH": tree + os.pathsep + os.environ.get("PYTHONPATH", "")}
    probe = subprocess.run([sys.executable, "-c", "import torchrl_marl_attack as t; print(t.__file__)"], cwd=tree,
                           env=env, capture_output=True, text=True, check=True).stdout.strip()
    if not os.path.realpath(probe).startswith(os.path.realpath(tree)):
        raise SystemExit(f"{label}: imported {probe}, not the package of {tree}")
    log = os.path.join(workdir, f"{label}.log")
    print(f"[{label}] {' '.join(command(task, args, out, label))} (in {tree}, log {log})", flush=True)
    start = time.perf_counter()
    with open(log, "w") as f:
        proc = subprocess.run([sys.executable, *command(task, args, out, label)], cwd=tree, env=env, stdout=f,
                              stderr=subprocess.STDOUT)
    wall = time.perf_counter() - start
    if proc.returncode:
        raise SystemExit(f"{label} failed (exit {proc.returncode}); see {log}")
    result = {"label": label, "tree": tree, "wall_s": wall}
    if task == "paper":
        result["kinds"] = kinds(out)
    else:
        history = json.load(open(os.path.join(out, "evaluations.json")))
        result["env_steps"] = history[-1]["step"] if history else args.steps
        result["env_steps_per_s"] = result["env_steps"] / wall
    print(f"[{label}] {wall / 60:.2f} min", flush=True)
    return result


def kinds(out: str) -> dict:
    """Seconds and cells per kind of cell of a paper run (``<threat>/<crafter>``), summed from every cell's
    ``results.json`` under ``out/cells`` (0.2 and today lay the folders out differently; both record these)."""
    totals: dict = collections.defaultdict(lambda: [0.0, 0])
    seen = set()  # a computation written to several cells' folders (one signature) counts once
    for folder, _, files in sorted(os.walk(os.path.join(out, "cells"))):
        if "results.json" in files:
            text = open(os.path.join(folder, "results.json")).read()
            if text in seen:
                continue
            seen.add(text)
            r = json.loads(text)
            kind = f"{r.get('attack') or 'none'}/{r.get('crafter') or '-'}"
            totals[kind][0] += float(r.get("wall_s", 0.0))
            totals[kind][1] += 1
    return {k: {"wall_s": v[0], "cells": v[1]} for k, v in sorted(totals.items())}


def print_kinds(results: dict) -> None:
    """The per-kind table: cells and battle seconds (mean over rounds) of each tree, and their ratio.

    A cell's seconds are its own wall time: where cells ran in several worker processes at once, the
    seconds of a tree add up to more than its wall time (each cell also ran beside another)."""
    names = sorted({k for v in results.values() for x in v for k in x["kinds"]})
    print(f"  {'kind of cell':<20} {'release cells':>13} {'release s':>10} {'checkout cells':>14} {'checkout s':>11} "
          f"{'ratio':>6}")
    for n in names:
        row = []
        for k in ("release", "checkout"):
            got = [x["kinds"].get(n, {"wall_s": 0.0, "cells": 0}) for x in results[k]]
            row += [got[0]["cells"], sum(g["wall_s"] for g in got) / len(got)]
        ratio = f"{row[3] / row[1]:.2f}" if row[1] else "-"
        print(f"  {n:<20} {row[0]:>13} {row[1]:>10.1f} {row[2]:>14} {row[3]:>11.1f} {ratio:>6}")


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", choices=["paper", "train"], required=True)
    p.add_argument("--rev", default=RELEASE, help=f"the earlier release (default {RELEASE}, version 0.2.0)")
    p.add_argument("--config-name", default=None, help="paper: another config of recipes/config (both trees)")
    p.add_argument("--steps", type=int, default=100_000, help="train: env steps")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads of both trees (default: each tree's own, as `make paper` runs it: 0.2 one "
                        "process of 2 threads, today one thread per worker process, a worker per CPU)")
    p.add_argument("--set", nargs="*", default=[], help="more Hydra overrides, given to both trees")
    p.add_argument("--checkout-set", nargs="*", default=[],
                   help="overrides for this checkout only, e.g. victims_all=[0]: the paper grid of 0.2's cells "
                        "(today's per-victim table adds victims 1-4; victim 0's cells are Table 1 and 2's)")
    p.add_argument("--order", choices=["release-first", "checkout-first"], default="release-first")
    p.add_argument("--repeat", type=int, default=1, help="rounds, alternating the order")
    p.add_argument("--workdir", default=None, help="where the trees, outputs and logs go (default: a temp folder)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.steps < 1 or args.repeat < 1 or (args.threads is not None and args.threads < 1):
        p.error(f"--steps, --repeat and --threads must be >= 1 (got {args.steps}, {args.repeat}, {args.threads})")
    workdir = os.path.abspath(args.workdir or tempfile.mkdtemp(prefix="versus_release_"))  # the runs cd into their trees
    os.makedirs(workdir, exist_ok=True)
    trees = {"release": extract(args.rev, workdir), "checkout": ROOT}
    order = ["release", "checkout"] if args.order == "release-first" else ["checkout", "release"]
    results = collections.defaultdict(list)
    for r in range(args.repeat):
        for label in order if r % 2 == 0 else order[::-1]:
            results[label].append(run(trees[label], f"{label}{r}", args.task, args, workdir))
    mean = {k: sum(x["wall_s"] for x in v) / len(v) for k, v in results.items()}
    summary = {"task": args.task, "rev": args.rev, "threads": args.threads, "runs": dict(results),
               "wall_s": mean, "wall_ratio_checkout_over_release": mean["checkout"] / mean["release"]}
    if args.task == "train":
        rate = {k: sum(x["env_steps_per_s"] for x in v) / len(v) for k, v in results.items()}
        summary["env_steps_per_s"] = rate
        summary["speedup"] = rate["checkout"] / rate["release"]
    if args.json:
        print(json.dumps(summary))
        return summary
    threads = "each tree's default threads" if args.threads is None else f"{args.threads} threads"
    print(f"\n{args.task}, {threads}, release {args.rev} vs this checkout (mean of {args.repeat}):")
    print(f"  wall: release {mean['release'] / 60:.2f} min, checkout {mean['checkout'] / 60:.2f} min, "
          f"ratio checkout/release {summary['wall_ratio_checkout_over_release']:.2f}")
    if args.task == "train":
        print(f"  env-steps/s: release {summary['env_steps_per_s']['release']:.0f}, checkout "
              f"{summary['env_steps_per_s']['checkout']:.0f}, speed-up {summary['speedup']:.2f}x")
    else:
        print_kinds(results)
    return summary


if __name__ == "__main__":
    main()
