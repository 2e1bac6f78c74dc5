"""JaxMARL's SMAX as a baseline for ``benchmarks/env_throughput.py``: env-steps/s of its 2s3z.

SMAX (``jaxmarl.make("HeuristicEnemySMAX", scenario=map_name_to_scenario("2s3z"))``) runs
its jitted step, ``vmap``-ed over ``num_envs`` battles, inside one ``lax.scan`` of T steps,
with a uniformly random legal action per agent drawn inside jit from
``get_avail_actions`` (so the policy is inside the timed loop, as in ours) and SMAX's own
auto-reset of finished battles (``MultiAgentEnv.step``), the counterpart of our
``step_and_maybe_reset``. Each configuration is compiled and run three times untimed (the
state's types settle after the first call, which costs a second trace), then the scan of
``--chunk`` steps is called as many times as last about ``--seconds``, timed to
``block_until_ready``.

This file imports jax, and nothing else of the project does: ``env_throughput.py
--baseline smax`` runs it in a subprocess (one XLA CPU thread unless ``--threads`` says
otherwise), with the interpreter of ``--baseline-python`` (default: the current one;
``make bench`` installs jax and jaxmarl, pinned, CPU, from the ``bench`` extra)::

    .venv/bin/python benchmarks/smax_baseline.py --num-envs 1024 4096 --seconds 2 --json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--map", default="2s3z")
    p.add_argument("--num-envs", type=int, nargs="+", default=[1024, 4096])
    p.add_argument("--seconds", type=float, default=2.0)
    p.add_argument("--threads", type=int, default=1, help="XLA CPU threads (1: no intra-op parallelism)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--chunk", type=int, default=32, help="steps per jitted lax.scan")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.threads == 1:  # before jax is imported
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                                   " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1").strip()
    try:
        import jax
        import jax.numpy as jnp
        from jaxmarl import make
        from jaxmarl.environments.smax import map_name_to_scenario
    except ImportError as e:
        print(f"the SMAX baseline needs jax and jaxmarl ({e}); `make bench` installs them (the bench extra)",
              file=sys.stderr)
        return 2
    env = make("HeuristicEnemySMAX", scenario=map_name_to_scenario(args.map))
    agents = env.agents

    def build(num_envs: int, steps: int):
        def step_fn(carry, _):
            key, state = carry
            key, k_act, k_step = jax.random.split(key, 3)
            avail = jax.vmap(env.get_avail_actions)(state)
            keys = jax.random.split(k_act, len(agents))
            actions = {a: jax.random.categorical(k, jnp.where(avail[a] > 0, 0.0, -1e9)) for a, k in zip(agents, keys)}
            _, state, _, done, _ = jax.vmap(env.step)(jax.random.split(k_step, num_envs), state, actions)
            return (key, state), done["__all__"].sum()

        @jax.jit
        def rollout(key, state):
            (key, state), dones = jax.lax.scan(step_fn, (key, state), None, length=steps)
            return key, state, dones.sum()

        return rollout

    for num_envs in args.num_envs:
        key = jax.random.PRNGKey(args.seed)
        key, k = jax.random.split(key)
        _, state = jax.vmap(env.reset)(jax.random.split(k, num_envs))
        rollout = build(num_envs, args.chunk)
        for _ in range(3):  # compile; the state's types settle after the first call (a retrace), then warm
            key, state, _ = jax.block_until_ready(rollout(key, state))
        t0 = time.perf_counter()
        key, state, _ = jax.block_until_ready(rollout(key, state))
        calls = max(1, round(args.seconds / max(time.perf_counter() - t0, 1e-6)))
        resets = 0
        t0 = time.perf_counter()
        for _ in range(calls):  # a Python loop over jitted scans of --chunk steps: its overhead is negligible
            key, state, done = rollout(key, state)
            resets += done
        jax.block_until_ready(state)
        seconds = time.perf_counter() - t0
        steps = calls * args.chunk
        row = {"baseline": "smax", "map": args.map, "num_envs": num_envs, "threads": args.threads, "steps": steps,
               "seconds": seconds, "env_steps_per_s": num_envs * steps / seconds,
               "resets_per_s": float(resets) / seconds, "jax": jax.__version__}
        print(json.dumps(row) if args.json else
              f"SMAX {args.map} num_envs={num_envs}: {row['env_steps_per_s']:,.0f} env-steps/s "
              f"({steps} steps in {seconds:.2f} s, {row['resets_per_s']:.0f} resets/s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
