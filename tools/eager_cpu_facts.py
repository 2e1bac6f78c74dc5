"""Facts of eager torch on this CPU that bound a bit-identical faster battle step (issue 16).

    python tools/eager_cpu_facts.py              # about 10 s
    python tools/eager_cpu_facts.py --compile    # also torch.compile's sqrt and sum (about 30 s more)

Prints, at the battle's pair shape (4096 battles x 10 x 10 units, float32, one thread):

1. the cost of the kinds of op the step is made of: a contiguous add, a broadcast ``alive_i & alive_j``,
   ``torch.where`` with a scalar (its loop is not vectorised: a random mask costs several times an
   all-true one), ``float * bool``, ``min(-1)`` over 10 units, a strided [side, other side] block,
   and the same in a unit-major layout ([U, U, B], battles innermost) with the transposing copy it
   needs (median ms of 30 calls);
2. rounding: the share of float32 ``torch.sqrt`` results that differ from the correctly rounded ones
   (the float64 root rounded to float32), and with ``--compile`` whether inductor's sqrt and sum give
   eager's bits;
3. summation order: whether a sum over the innermost dimension of 10 equals the same sum over an outer
   dimension (sequential), whether "the elements past the last full 8-lane vector first, then
   the lanes in order" reproduces it, and for which numbers of units (2..47) it does; with
   ``--compile``, whether inductor's sqrt, sum and norm give eager's bits.

These decide what a faster step may change: a battle-last layout ([U, U, B]) turns the innermost
sums of ``Battle._separate`` into outer ones, and a compiled step rounds its square roots otherwise.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch


def _median_ms(fn, calls: int = 30) -> float:
    fn()
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def op_costs(batch: int = 4096, units: int = 10) -> dict[str, float]:
    g = torch.Generator().manual_seed(0)
    d = torch.rand(batch, units, units, generator=g) * 10
    e = torch.rand(batch, units, units, generator=g) * 10
    m = d > 5
    alive = torch.rand(batch, units, generator=g) > 0.2
    half = units // 2
    alive_t = alive.t().contiguous()
    d_t = d.permute(1, 2, 0).contiguous()
    return {
        "add, contiguous": _median_ms(lambda: d + e),
        "bool & bool, contiguous": _median_ms(lambda: m & m),
        "alive_i & alive_j (broadcast)": _median_ms(lambda: alive[:, :, None] & alive[:, None, :]),
        "float <= scalar": _median_ms(lambda: d <= 6.0),
        "torch.where(random mask, x, 0.0)": _median_ms(lambda: torch.where(m, d, 0.0)),
        "torch.where(all-true mask, x, 0.0)": _median_ms(lambda: torch.where(d >= 0, d, 0.0)),
        "float * bool": _median_ms(lambda: d * m),
        "min(-1) over the units": _median_ms(lambda: d.min(-1)),
        "sum(-1) over the units": _median_ms(lambda: d.sum(-1)),
        "[side, other side] block <= scalar": _median_ms(lambda: d[:, :half, half:] <= 6.0),
        "unit-major [U, U, B]: alive_i & alive_j": _median_ms(lambda: alive_t[:, None] & alive_t[None]),
        "unit-major [U, U, B]: min(1) over the units": _median_ms(lambda: d_t.min(1)),
        "unit-major [U, U, B]: amin(1) over the units": _median_ms(lambda: d_t.amin(1)),
        "transposing copy [U, U, B] -> [B, U, U]": _median_ms(lambda: d_t.permute(2, 0, 1).contiguous()),
        "[U, B] add (one op of a per-unit step)": _median_ms(lambda: alive_t.float() + alive_t.float()),
    }


def sqrt_rounding(n: int = 1_000_000) -> float:
    """Share of eager float32 sqrt results that are not the correctly rounded root."""
    x = torch.rand(n, generator=torch.Generator().manual_seed(0)) * 400
    return (x.sqrt() != x.double().sqrt().float()).float().mean().item()


def _emulated_inner_sum(x: torch.Tensor, lanes: int = 8) -> torch.Tensor:
    """x [rows, n] summed in the order this script checks: the tail past the last full vector, then the lanes."""
    rows, units = x.shape
    full = units // lanes * lanes
    total = torch.zeros(rows)
    if not full:
        return total
    vector = [x[:, k].clone() for k in range(lanes)]
    for start in range(lanes, full, lanes):
        vector = [v + x[:, start + k] for k, v in enumerate(vector)]
    for k in range(full, units):
        total = total + x[:, k]
    for v in vector:
        total = total + v
    return total


def summation_order(rows: int = 40960, units: int = 10) -> dict[str, object]:
    g = torch.Generator().manual_seed(0)

    def sample(n):
        return torch.randn(rows, n, generator=g) * torch.rand(rows, n, generator=g).pow(4) * 100

    x = sample(units)
    inner = x.sum(-1)
    outer = x.t().contiguous().sum(0)
    sequential = torch.zeros(rows)
    for k in range(units):
        sequential = sequential + x[:, k]
    holds = [n for n in range(2, 48) if torch.equal((v := sample(n)).sum(-1), _emulated_inner_sum(v))]
    return {"inner sum == outer sum": torch.equal(inner, outer),
            "outer sum == sequential": torch.equal(outer, sequential),
            "inner sum == tail first, then 8 lanes in order": torch.equal(inner, _emulated_inner_sum(x)),
            "that order holds for n in": f"{holds[0]}..{holds[-1]}" + ("" if holds == list(range(holds[0], holds[-1] + 1))
                                                                       else f" (not contiguous: {holds})") if holds else "none"}


def compiled_bits() -> dict[str, bool]:
    g = torch.Generator().manual_seed(0)
    x = torch.rand(4096, 10, 10, generator=g) * 100
    v = torch.randn(4096, 5, 2, generator=g) * 10
    return {"compiled sqrt == eager sqrt": torch.equal(torch.compile(torch.sqrt)(x), x.sqrt()),
            "compiled sum(-1) == eager sum(-1)": torch.equal(torch.compile(lambda t: t.sum(-1))(x), x.sum(-1)),
            "compiled norm(dim=-1) == eager norm": torch.equal(torch.compile(lambda t: t.norm(dim=-1))(v),
                                                                v.norm(dim=-1))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--compile", action="store_true", help="also check torch.compile's sqrt and sum")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, CPU capability {torch.backends.cpu.get_cpu_capability()}, "
          f"{args.threads} thread(s)")
    print("1. ms per call at [4096, 10, 10] float32:")
    for name, ms in op_costs().items():
        print(f"   {name:48s} {ms:7.3f}")
    print(f"2. eager float32 sqrt not correctly rounded: {100 * sqrt_rounding():.1f}% of inputs")
    print("3. summation over 10 units:")
    for name, value in summation_order().items():
        print(f"   {name}: {value}")
    if args.compile:
        for name, value in compiled_bits().items():
            print(f"   {name}: {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
