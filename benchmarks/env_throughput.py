"""Throughput of the TorchRL combat env under random legal actions.

Steps ``CombatEnv`` the way TorchRL's collectors do, through
``env.step_and_maybe_reset(td)`` (``env.step``, the ``step_mdp`` carry and the
vectorised partial reset of finished battles), with one uniformly random legal
action per agent drawn from ``td["agents", "action_mask"]`` by
:func:`torchrl_marl_attack.modules.heuristic.sample_legal`. For every
(num_envs, threads) pair it warms up, picks a step count that lasts about
``--seconds``, times exactly that many steps and reports::

    env_steps_per_s   = num_envs * steps / seconds
    agent_steps_per_s = env_steps_per_s * n_agents
    resets_per_s      = finished battles (hence partial resets) per second

After the reset every battle gets a random age in [0, episode_limit) (``--no-stagger``
turns this off), so that even a 2 s window at 4096 battles sees the steady-state rate of
episode ends and partial resets instead of none. The policy (action sampling) is
inside the timed loop, as in a collector; its share is reported separately
(``policy_ms_per_step``) together with the env-only rate.

Run from the repository root (about 20 s with the defaults on an idle 2-core CPU)::

    .venv/bin/python benchmarks/env_throughput.py
    .venv/bin/python benchmarks/env_throughput.py --map 2s3z --num-envs 1 64 1024 4096 --threads 1 2 --seconds 2
    .venv/bin/python benchmarks/env_throughput.py --no-validate --json      # one JSON object per line
    .venv/bin/python benchmarks/env_throughput.py --num-envs 4096 --repeat 5  # median of 5 windows
    .venv/bin/python benchmarks/env_throughput.py --device cuda --num-envs 4096 32768 --threads 1
    .venv/bin/python benchmarks/env_throughput.py --baseline smax --num-envs 1024 4096 --threads 1  # ratio to SMAX
    .venv/bin/python benchmarks/env_throughput.py --battle eager compiled --baseline smax --num-envs 1024 4096 --threads 1

``--battle compiled`` builds the envs with ``compile_battle=True`` (the battle's rules through
``torch.compile``, bit for bit the same trajectories); its compilation runs before the warm-up, untimed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import torch

# runnable from a checkout without installing the package
_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

import torchrl_marl_attack as tma  # noqa: E402
from torchrl_marl_attack.modules.heuristic import sample_legal  # noqa: E402

MASK_KEY = ("agents", "action_mask")
ACTION_KEY = ("agents", "action")


def _cpu_snapshot():
    """(busy CPU seconds of the whole machine, steal seconds, this process's CPU seconds), Linux only."""
    try:
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    hz = os.sysconf("SC_CLK_TCK")
    user, nice, system, idle, iowait, irq, softirq, steal = (fields + [0] * 8)[:8]
    return (user + nice + system + irq + softirq) / hz, steal / hz, time.process_time()


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _run_steps(env, td, n_steps: int, generator: torch.Generator):
    """Runs ``n_steps`` collector-style steps.

    Returns (td, seconds, policy_seconds, resets, load), ``load`` being the other
    processes' CPU use during the window (or None where /proc/stat is missing).
    """
    device = env.device
    resets = torch.zeros((), dtype=torch.long, device=device)
    policy_s = 0.0
    _sync(device)
    cpu0 = _cpu_snapshot()
    start = time.perf_counter()
    for _ in range(n_steps):
        t0 = time.perf_counter()
        td.set(ACTION_KEY, sample_legal(td.get(MASK_KEY), generator))  # sample_legal syncs on CUDA anyway
        policy_s += time.perf_counter() - t0
        out, td = env.step_and_maybe_reset(td)
        resets += out.get(("next", "done")).sum()
    _sync(device)
    elapsed = time.perf_counter() - start
    cpu1 = _cpu_snapshot()
    load = None
    if cpu0 is not None and cpu1 is not None and elapsed > 0:
        # other processes' CPU use and hypervisor steal during the window, in cores
        others = ((cpu1[0] - cpu0[0]) - (cpu1[2] - cpu0[2])) / elapsed
        load = {"others_cpu_cores": max(others, 0.0), "steal_cores": (cpu1[1] - cpu0[1]) / elapsed}
    return td, elapsed, policy_s, int(resets), load


def _stagger(env, generator: torch.Generator) -> None:
    """Gives every battle a random age in [0, episode_limit), as in a long-running collector.

    All battles start together after ``env.reset()``, so a short timed window would see
    no episode end at all (random play mostly runs into the 120-step limit) and would
    leave the partial-reset path out. Staggering the step counters spreads the time-limit
    truncations uniformly, so the window sees about the steady-state reset rate.
    """
    limit = env.map.episode_limit
    ages = torch.randint(0, limit, (env.num_envs,), generator=generator, device=env.device)
    env.battle.steps.copy_(ages)
    env.vmas_env.steps.copy_(ages.to(env.vmas_env.steps.dtype))


def bench_one(env, threads: int, seconds: float, warmup: int, min_steps: int, seed: int,
              stagger: bool = True, repeat: int = 1) -> dict:
    torch.set_num_threads(threads)
    generator = torch.Generator(device=env.device).manual_seed(seed)
    env.set_seed(seed)
    td = env.reset()
    if stagger:
        _stagger(env, generator)
    if env.battle.compiled:  # compile (and settle any recompilation) before the calibrated warm-up
        td, *_ = _run_steps(env, td, 3, generator)
    # warm-up (also the calibration of the step count)
    td, warm_s, _, _, _ = _run_steps(env, td, warmup, generator)
    per_step = max(warm_s / max(warmup, 1), 1e-6)
    n_steps = max(min_steps, math.ceil(seconds / per_step))
    windows = []
    for _ in range(max(repeat, 1)):
        td, *window = _run_steps(env, td, n_steps, generator)
        windows.append(window)
    # the median window (by time) when repeated
    order = sorted(range(len(windows)), key=lambda i: windows[i][0])
    elapsed, policy_s, resets, load = windows[order[len(order) // 2]]
    env_steps = env.num_envs * n_steps
    env_only_s = max(elapsed - policy_s, 1e-12)
    return {
        "map": env.map.name,
        "num_envs": env.num_envs,
        "threads": threads,
        "device": str(env.device),
        "validate_actions": env.validate_actions,
        "battle": "compiled" if env.battle.compiled else "eager",
        "stagger": stagger,
        "n_agents": env.n_agents,
        "steps": n_steps,
        "seconds": elapsed,
        "ms_per_step": 1e3 * elapsed / n_steps,
        "policy_ms_per_step": 1e3 * policy_s / n_steps,
        "env_steps_per_s": env_steps / elapsed,
        "agent_steps_per_s": env_steps * env.n_agents / elapsed,
        "env_only_steps_per_s": env_steps / env_only_s,
        "resets": resets,
        "resets_per_s": resets / elapsed,
        # CPU used by other processes / stolen by the hypervisor during the timed window
        # (cores; None off Linux): a busy machine makes the figures, threads=2 above all, unreliable
        "others_cpu_cores": None if load is None else load["others_cpu_cores"],
        "steal_cores": None if load is None else load["steal_cores"],
        "repeat": len(windows),
        "env_steps_per_s_windows": [env_steps / w[0] for w in windows],
    }


def _fmt(x: float) -> str:
    return f"{x:,.0f}" if x >= 100 else f"{x:.2f}"


def print_table(rows: list[dict]) -> None:
    cols = [
        ("battle", "battle", str),
        ("num_envs", "num_envs", str),
        ("threads", "thr", str),
        ("steps", "steps", str),
        ("ms_per_step", "ms/step", lambda x: f"{x:.2f}"),
        ("policy_ms_per_step", "policy ms", lambda x: f"{x:.2f}"),
        ("env_steps_per_s", "env-steps/s", _fmt),
        ("agent_steps_per_s", "agent-steps/s", _fmt),
        ("env_only_steps_per_s", "env-only steps/s", _fmt),
        ("resets", "resets", str),
        ("resets_per_s", "resets/s", _fmt),
        ("others_cpu_cores", "other load", lambda x: "n/a" if x is None else f"{x:.2f}"),
    ]
    cells = [[f(r[k]) for k, _, f in cols] for r in rows]
    widths = [max(len(h), *(len(c[i]) for c in cells)) for i, (_, h, _) in enumerate(cols)]
    print("  ".join(h.rjust(w) for (_, h, _), w in zip(cols, widths)))
    print("  ".join("-" * w for w in widths))
    for c in cells:
        print("  ".join(v.rjust(w) for v, w in zip(c, widths)))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=__doc__.split("\n", 1)[1])
    parser.add_argument("--map", default="2s3z", help=f"one of {sorted(tma.MAPS)}")
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1, 64, 1024, 4096])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch.set_num_threads values")
    parser.add_argument("--seconds", type=float, default=2.0, help="target timed seconds per configuration")
    parser.add_argument("--warmup", type=int, default=5, help="untimed warm-up steps (also used to calibrate)")
    parser.add_argument("--min-steps", type=int, default=10, help="timed steps at least")
    parser.add_argument("--repeat", type=int, default=1,
                        help="timed windows per configuration; the median one is reported")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-validate", action="store_true",
                        help="build the env with validate_actions=False (no per-step mask check)")
    parser.add_argument("--no-stagger", action="store_true",
                        help="start every battle at step 0 (a short window then sees few or no resets)")
    parser.add_argument("--json", action="store_true", help="print one JSON object per configuration per line")
    parser.add_argument("--battle", nargs="+", choices=["eager", "compiled"], default=["eager"],
                        help="the battle's rules eager (default) and/or through torch.compile (compile_battle=True)")
    parser.add_argument("--baseline", choices=["smax"], default=None,
                        help="also time JaxMARL's SMAX on the same map and battle counts, in the same run "
                             "(benchmarks/smax_baseline.py in a subprocess, one XLA thread), and print the ratio")
    parser.add_argument("--baseline-python", default=sys.executable,
                        help="the interpreter that has jax and jaxmarl (default: this one; `make bench` installs them)")
    args = parser.parse_args(argv)
    if any(n < 1 for n in args.num_envs) or any(t < 1 for t in args.threads) or args.repeat < 1:
        parser.error("--num-envs, --threads and --repeat must be >= 1")

    rows = []
    for num_envs in args.num_envs:
        for battle in args.battle:
            env = tma.make_env(args.map, num_envs=num_envs, device=args.device, seed=args.seed,
                               validate_actions=not args.no_validate, compile_battle=battle == "compiled")
            for threads in args.threads:
                row = bench_one(env, threads, args.seconds, args.warmup, args.min_steps, args.seed,
                                stagger=not args.no_stagger, repeat=args.repeat)
                rows.append(row)
                if args.json:
                    print(json.dumps(row), flush=True)
            env.close()
    if not args.json:
        r0 = rows[0]
        print(f"map {r0['map']} ({r0['n_agents']} agents), device {r0['device']}, "
              f"validate_actions={r0['validate_actions']}, stagger={r0['stagger']}, torch {torch.__version__}, {os.cpu_count()} CPUs")
        print_table(rows)
        busy = [r for r in rows if (r["others_cpu_cores"] or 0) + (r["steal_cores"] or 0) > 0.2]
        if busy:
            print(f"warning: other processes used CPU during {len(busy)} configuration(s) ('other load' in cores); "
                  "rerun on an idle machine for reliable figures")
    if args.baseline == "smax":
        return smax_ratio(args, rows)
    return 0


def smax_ratio(args, rows: list[dict]) -> int:
    """Times SMAX at the same battle counts (a subprocess: jax stays out of this one) and prints ours / SMAX."""
    import subprocess

    script = os.path.join(os.path.dirname(os.path.abspath(__file__)), "smax_baseline.py")
    proc = subprocess.run([args.baseline_python, script, "--map", args.map, "--num-envs", *map(str, args.num_envs),
                           "--seconds", str(args.seconds), "--threads", "1", "--seed", str(args.seed), "--json"],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        print(proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "the SMAX baseline failed",
              file=sys.stderr)
        return proc.returncode
    smax = {r["num_envs"]: r for r in map(json.loads, (line for line in proc.stdout.splitlines()
                                                       if line.startswith("{")))}
    print(f"\nagainst JaxMARL SMAX ({args.map}, jitted step in lax.scan, random legal actions inside jit, "
          f"one XLA thread; ours with torch threads=1), measured in this run:")
    print("| battles | our battle | ours env-steps/s | SMAX env-steps/s | ours / SMAX |")
    print("|---|---|---|---|---|")
    for n in args.num_envs:
        for ours in (r for r in rows if r["num_envs"] == n and r["threads"] == 1):
            if n not in smax:
                continue
            o, b = ours["env_steps_per_s"], smax[n]["env_steps_per_s"]
            print(f"| {n} | {ours['battle']} | {o:,.0f} | {b:,.0f} | {o / b:.2f}x |")
            if args.json:
                print(json.dumps({"num_envs": n, "battle": ours["battle"], "ours": o, "smax": b, "ratio": o / b,
                                  "jax": smax[n]["jax"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
