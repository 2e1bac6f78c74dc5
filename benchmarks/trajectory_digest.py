"""A digest of the battle's trajectories: the guard a faster battle step must pass.

Plays ``--num-envs`` battles of ``--map`` from one seed of one seed stream for ``--steps``
steps through ``env.step_and_maybe_reset`` (finished battles reset, as in a collector),
with uniformly random legal actions from a seeded generator, and hashes (SHA-256) every
observation, action mask, state, reward, done flag and action, byte for byte, in order.
A change to the battle's step that keeps its dynamics bit for bit keeps the digest; any
other change (one ULP of one observation) changes it.

    .venv/bin/python benchmarks/trajectory_digest.py                       # prints the digest
    .venv/bin/python benchmarks/trajectory_digest.py --check <DIGEST>      # exit 1 if it differs

Bit-identity holds on one machine and one torch build: another CPU (vector width) or torch
version may round differently, so compare digests made side by side, e.g. of two checkouts:
``git worktree add /tmp/before <commit>`` then this script with ``PYTHONPATH=/tmp/before``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import torch

def digest(map_name: str = "2s3z", num_envs: int = 64, steps: int = 300, seed: int = 0, stream: str = "eval",
           enemy_ai: str = "sticky") -> str:
    """The SHA-256 of ``steps`` steps of ``num_envs`` battles (see the module docstring)."""
    import torchrl_marl_attack as tma
    from torchrl_marl_attack.envs.digest import trajectory_digest
    from torchrl_marl_attack.modules import RandomLegalPolicy

    env = tma.make_env(map_name, num_envs=num_envs, seed=seed, stream=stream, enemy_ai=enemy_ai)
    return trajectory_digest(env, RandomLegalPolicy(seed=seed), steps)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--map", default="2s3z")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stream", default="eval")
    p.add_argument("--enemy-ai", default="sticky")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--check", default=None, help="a digest to compare with (exit status 1 if it differs)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    value = digest(args.map, args.num_envs, args.steps, args.seed, args.stream, args.enemy_ai)
    record = {"map": args.map, "num_envs": args.num_envs, "steps": args.steps, "seed": args.seed,
              "stream": args.stream, "enemy_ai": args.enemy_ai, "torch": torch.__version__, "digest": value,
              "wall_s": round(time.perf_counter() - start, 2)}
    print(json.dumps(record))
    if args.check is not None and args.check != value:
        print(f"digest differs: {value} != {args.check}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
