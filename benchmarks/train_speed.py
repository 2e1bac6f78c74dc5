"""Training speed of the QMIX recipe: env-steps/s (collection and learning together).

Two uses::

    # a short timed run of recipes/train_team.py (2s3z defaults, 60k env steps)
    python benchmarks/train_speed.py --steps 60000
    # the same under cProfile: the share of the wall time in each phase of the run
    python benchmarks/train_speed.py --steps 60000 --profile threads=1
    # read a finished run: steps/s over the run and the wall time to a win rate
    python benchmarks/train_speed.py --run outputs/train_team/2s3z_seed0 --target 0.95

For reference, pymarl's QMIX on StarCraft II takes about 9.5 h for 2M steps on a
V100, about 58 env-steps/s.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def from_run(folder: str, target: float) -> dict:
    history = json.load(open(os.path.join(folder, "evaluations.json")))
    if not history:
        raise SystemExit(f"{folder}/evaluations.json has no evaluation yet")
    last = history[-1]
    reached = next((h for h in history if h["win_rate"] >= target), None)
    return {
        "run": folder,
        "steps": last["step"],
        "wall_s": last["wall_s"],
        "env_steps_per_s": last["step"] / last["wall_s"],
        "target_win_rate": target,
        "steps_to_target": reached["step"] if reached else None,
        "wall_s_to_target": reached["wall_s"] if reached else None,
        "best_win_rate": max(h["win_rate"] for h in history),
    }


#: phases of a training run -> the functions whose cumulative time is that phase's (file suffix, name)
PHASES = {
    "collection (env steps and acting)": [("torchrl/collectors/_single.py", "rollout")],
    "update: loss forward": [("torchrl_marl_attack/objectives/qmix.py", "forward")],
    "update: backward": [("torch/_tensor.py", "backward")],
    "update: optimiser step": [("torch/optim/rmsprop.py", "step")],
    "update: replay sampling": [("replay_buffers/tensordict.py", "sample")],
    "evaluation": [("torchrl_marl_attack/evaluation/evaluate.py", "evaluate")],
}


def phase_shares(stats, wall: float) -> dict:
    """Seconds and share of ``wall`` per phase of :data:`PHASES`, from ``pstats.Stats.stats`` (the phases do not
    nest: a backward or a sample runs outside the collector's rollout)."""
    out = {}
    for phase, funcs in PHASES.items():
        seconds = sum(ct for (file, _, name), (_, _, _, ct, _) in stats.items()
                      if any(file.endswith(f) and name == n for f, n in funcs))
        out[phase] = {"s": round(seconds, 2), "share": round(seconds / wall, 3)}
    return out


def timed_run(steps: int, overrides: list[str], profile: bool = False) -> dict:
    import cProfile
    import pstats

    from torchrl_marl_attack.experiments import compose_config
    from torchrl_marl_attack.training import train_team as train

    profiler = cProfile.Profile() if profile else None
    with tempfile.TemporaryDirectory() as out:
        cfg = compose_config(os.path.join(ROOT, "recipes", "config"), "train_team",
                             [f"total_steps={steps}", f"eval.interval={steps}", "eval.episodes=32", f"output_dir={out}",
                              "resume=false", "eval.stop_win_rate=null", *overrides])
        start = time.perf_counter()
        if profiler is not None:
            profiler.runcall(train, cfg)
        else:
            train(cfg)
        seconds = time.perf_counter() - start
    result = {"map": cfg.map, "steps": steps, "wall_s": seconds, "env_steps_per_s": steps / seconds,
              "num_envs": cfg.env.num_envs, "updates_per_episode": cfg.buffer.updates_per_episode}
    if profiler is not None:  # cProfile slows the Python side: shares, not speeds
        result["profiled_phases"] = phase_shares(pstats.Stats(profiler).stats, seconds)
    return result


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=60_000, help="env steps of the timed run")
    p.add_argument("--run", default=None, help="read this finished training folder instead of training")
    p.add_argument("--target", type=float, default=0.95, help="win rate whose wall time to report (--run)")
    p.add_argument("--profile", action="store_true", help="timed run under cProfile: the share of each phase")
    p.add_argument("overrides", nargs="*", help="Hydra-style overrides for the timed run, e.g. map=3m")
    args = p.parse_args(argv)
    result = from_run(args.run, args.target) if args.run else timed_run(args.steps, args.overrides, args.profile)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
