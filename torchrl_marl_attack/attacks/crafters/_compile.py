"""The crafters' compile helper: ``torch.compile`` of a function, per row count."""

from __future__ import annotations

import torch


def _compiled_in_rows(fn, rows: tuple[int, ...]):
    """``fn`` through ``torch.compile``, dynamic in the first dimension (the samples) of the arguments at
    the positions ``rows`` and static in every other: the feature count is then a constant of the generated
    loops (no tail test in the pair pass's inner loop: 0.92x its time at 96 features, the same results)."""
    compiled = torch.compile(fn)

    def call(*args):
        for k in rows:
            if args[k] is not None:
                torch._dynamo.maybe_mark_dynamic(args[k], 0)
        return compiled(*args)

    return call
