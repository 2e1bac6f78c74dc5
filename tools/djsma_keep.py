"""How often d-JSMA's first success (keep="first", the paper's rule) is not its cheapest.

    python tools/djsma_keep.py                # 4096 inputs, seed 0 (about 2 min, one thread)
    python tools/djsma_keep.py --batch 512

On the problem of ``crafter_speed.py`` (a random 96-64-64-11 ReLU network, random inputs
in [-1, 1], targets other than the clean choice), with its budget (50 iterations, L0 40):
runs JSMA from the clean input at every theta of d-JSMA's schedule, counts the samples
where a larger theta than the first successful one reaches the target with a strictly
smaller L1, and prints both ``DynamicJSMA`` modes' mean L1 and iterations, checking each
against the per-theta reference.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
from crafter_speed import make_problem  # noqa: E402

from torchrl_marl_attack.attacks import JSMA, DynamicJSMA, stateless_q  # noqa: E402

THETAS = (0.1, 0.3, 0.5, 0.7, 0.9)
BUDGET = dict(max_iter=50, max_l0=40, compile=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch", type=int, default=4096)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    net, x, target = make_problem(args.batch, args.seed)
    q = stateless_q(net)(None)
    start = time.perf_counter()
    runs = [JSMA(theta=t, **BUDGET)(x, target, q) for t in THETAS]  # every theta from the clean input
    won = torch.stack([r.success for r in runs], 1)  # [N, thetas]
    l1 = torch.stack([r.l1 for r in runs], 1).double().masked_fill(~won, torch.inf)
    any_win = won.any(1)
    first_l1 = l1.gather(1, won.float().argmax(1)[:, None]).squeeze(1)  # at the lowest successful theta
    cheaper = any_win & (l1 < first_l1[:, None]).any(1)
    first = DynamicJSMA(thetas=THETAS, **BUDGET)(x, target, q)
    cheapest = DynamicJSMA(thetas=THETAS, keep="cheapest", **BUDGET)(x, target, q)
    print(f"batch {args.batch}, seed {args.seed}, thetas {THETAS}, max_iter 50, max_l0 40 "
          f"({time.perf_counter() - start:.0f} s)")
    print(f"success at some theta {any_win.float().mean():.1%}; a larger theta strictly cheaper than the first "
          f"success: {int(cheaper.sum())} samples = {cheaper.float().mean():.1%} of all, "
          f"{cheaper[any_win].float().mean():.1%} of successes")
    print(f"mean L1 over successes: first {first.l1[first.success].mean():.2f}, cheapest "
          f"{cheapest.l1[cheapest.success].mean():.2f}; iterations per sample: first "
          f"{first.iterations.float().mean():.1f}, cheapest {cheapest.iterations.float().mean():.1f}")
    ok_first = torch.equal(first.success, any_win) and torch.allclose(first.l1[any_win], first_l1[any_win].float())
    ok_cheapest = torch.allclose(cheapest.l1[any_win], l1.min(1).values[any_win].float())
    print(f"checks: keep='first' equals the per-theta reference: {ok_first}; "
          f"keep='cheapest' reaches the minimum L1: {ok_cheapest}")


if __name__ == "__main__":
    main()
