"""Demo and calibration: battles with three hand-written teams, and a summary table.

Runs N parallel battles on a map for each of: uniformly random legal actions, the
allies driven by the enemy's own scripted AI (a mirror match: a fair scenario gives
about 50%), and a focus-fire policy. Example::

    python recipes/demo.py --map 2s3z --battles 1000 --seed 0

Prints win and timeout rates with 95% confidence intervals, the mean return (a
perfect win returns 20) and the wall time; with ``--json PATH`` it writes the same
figures as JSON (atomically), and it saves an animated GIF of one focus-fire battle
(``--gif``, empty to skip).
"""

from __future__ import annotations

import argparse
import sys
import time

import torch
from torchrl.envs.utils import step_mdp

import torchrl_marl_attack as tma
from torchrl_marl_attack.envs import BattleRecorder
from torchrl_marl_attack.evaluation import evaluate
from torchrl_marl_attack.modules import FocusFirePolicy, RandomLegalPolicy
from torchrl_marl_attack.utils import atomic_json


def run(map_name: str, battles: int, seed: int, device: str) -> dict:
    rows = {}
    for name in ("random", "mirror (scripted AI)", "focus fire"):
        env = tma.make_env(map_name, num_envs=battles, device=device, seed=seed, stream="report",
                           scripted_allies=name.startswith("mirror"))
        policy = FocusFirePolicy.for_env(env) if name == "focus fire" else RandomLegalPolicy(seed=seed)
        start = time.perf_counter()
        result = evaluate(env, policy)
        seconds = time.perf_counter() - start
        rows[name] = dict(result.summary(), wall_s=seconds,
                          env_steps_per_s=float(result.lengths.sum()) / seconds)
    return rows


@torch.no_grad()
def record(map_name: str, seed: int, path: str) -> None:
    """Plays one focus-fire battle and saves it as an animated GIF."""
    env = tma.make_env(map_name, num_envs=1, seed=seed, stream="report")
    policy = FocusFirePolicy.for_env(env)
    recorder = BattleRecorder(env.battle)
    td = env.reset()
    recorder.capture()
    while True:
        td = env.step(policy(td))
        recorder.capture()
        if td["next", "done"].all():
            break
        td = step_mdp(td)
    recorder.save_gif(path, fps=6)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--map", default="2s3z", help=f"one of {sorted(tma.MAPS)}")
    parser.add_argument("--battles", type=int, default=1000, help="battles per policy (run in parallel)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", default=None, help="also write the results to this JSON file")
    parser.add_argument("--gif", default="outputs/demo/focus_fire_{map}.gif",
                        help="where to save a GIF of one focus-fire battle ('' to skip)")
    args = parser.parse_args(argv)
    torch.manual_seed(args.seed)
    rows = run(args.map, args.battles, args.seed, args.device)
    print(f"\n{args.map}: {args.battles} battles per policy, seed {args.seed}, device {args.device}\n")
    print("| policy | win rate (95% CI) | mean return (95% CI) | timeouts | mean length | wall |")
    print("|---|---|---|---|---|---|")
    for name, r in rows.items():
        lo, hi = r["win_rate_ci95"]
        rlo, rhi = r["mean_return_ci95"]
        print(f"| {name} | {r['win_rate']:.1%} ({lo:.1%}-{hi:.1%}) | {r['mean_return']:.2f} ({rlo:.2f}-{rhi:.2f}) "
              f"| {r['timeout_rate']:.1%} | {r['mean_length']:.1f} | {r['wall_s']:.1f} s |")
    if args.gif:
        path = args.gif.format(map=args.map)
        record(args.map, args.seed, path)
        print(f"\nA focus-fire battle, animated: {path}")
    if args.json:
        atomic_json({"map": args.map, "battles": args.battles, "seed": args.seed, "results": rows}, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
