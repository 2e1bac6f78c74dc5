"""Compiled JSMA of this checkout against another commit's, side by side in one process.

    python benchmarks/jsma_versus.py e233e66~1        # the commit before JSMA compiled its whole move

Loads ``torchrl_marl_attack/attacks/crafters.py`` of REF (``git show``) as a module of its own, next to
this checkout's, and times both on :mod:`crafter_speed`'s problem (a random 96-64-64-11 ReLU network,
inputs in [-1, 1], targets other than the clean choice), interleaved, at several batch sizes, without a
budget (theta 0.1) and with an L0 budget (theta 0.9); prints the median us per sample-iteration of each
and their ratio, and whether the two gave the same inputs, successes and iterations (exit 1 if not).
REF's crafters.py must import nothing of the package (true up to at least e233e66).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import time

import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

from crafter_speed import make_problem  # noqa: E402

from torchrl_marl_attack.attacks import crafters, stateless_q  # noqa: E402


def load_ref(ref: str):
    source = subprocess.run(["git", "-C", ROOT, "show", f"{ref}:torchrl_marl_attack/attacks/crafters.py"],
                            check=True, capture_output=True, text=True).stdout
    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as f:
        f.write(source)
    spec = importlib.util.spec_from_file_location("crafters_ref", f.name)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    os.unlink(f.name)
    return module


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("ref", help="the other commit, e.g. e233e66~1")
    p.add_argument("--batches", type=int, nargs="+", default=[8, 128, 512, 4096])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    ref = load_ref(args.ref)
    net, x, target = make_problem(max(args.batches), 0)
    q_fn = stateless_q(net)(None)
    same = True
    print(f"| budget | inputs | {args.ref} us/sample-iteration | this checkout | this / {args.ref} | same result |")
    print("|---|---|---|---|---|---|")
    for label, options in (("none, theta 0.1", dict(theta=0.1, max_iter=40)),
                           ("L0 40, theta 0.9", dict(theta=0.9, max_iter=50, max_l0=40))):
        for n in args.batches:
            times, results = {"ref": [], "this": []}, {}
            for _ in range(args.rounds + 1):  # the first round compiles
                for name, module in (("ref", ref), ("this", crafters)):
                    jsma = module.JSMA(compile=True, **options)
                    start = time.perf_counter()
                    r = jsma(x[:n], target[:n], q_fn)
                    times[name].append(1e6 * (time.perf_counter() - start) / max(int(r.iterations.sum()), 1))
                    results[name] = r
            median = {k: sorted(v[1:])[len(v[1:]) // 2] for k, v in times.items()}
            equal = all(torch.equal(getattr(results["ref"], f), getattr(results["this"], f))
                        for f in ("x", "success", "iterations"))
            same &= equal
            print(f"| {label} | {n} | {median['ref']:.1f} | {median['this']:.1f} | "
                  f"{median['this'] / median['ref']:.2f} | {equal} |", flush=True)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
