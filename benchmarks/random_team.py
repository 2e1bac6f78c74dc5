"""The return of a team that acts at random: the floor a trained team's robustness report is read against.

    .venv/bin/python benchmarks/random_team.py vmas:navigation --max-steps 100 --episodes 128 n_agents=3
    .venv/bin/python benchmarks/random_team.py pettingzoo:mpe2.simple_spread_v4 --max-steps 25 --episodes 64 N=3

Uniformly random legal actions for every agent (``RandomLegalPolicy``, seeded) over ``--episodes``
episodes of seed ``--seed`` of seed stream ``--stream`` of the task (:func:`make_task_env`);
``key=value`` arguments are the task's own (read as Python literals where they parse). Prints one
JSON object: the summary of :func:`~torchrl_marl_attack.evaluation.evaluate`.
"""

from __future__ import annotations

import argparse
import ast
import json
import sys

import torch


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("task", help="a combat map, vmas:<scenario> or pettingzoo:<module>")
    p.add_argument("kwargs", nargs="*", help="the task's arguments, key=value")
    p.add_argument("--max-steps", type=int, default=None)
    p.add_argument("--episodes", type=int, default=128)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stream", default="eval")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_intermixed_args(argv)  # the task's key=value may come after the options
    kwargs = {}
    for item in args.kwargs:
        key, sep, value = item.partition("=")
        if not sep:
            p.error(f"task arguments are key=value, got {item!r}")
        try:
            kwargs[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            kwargs[key] = value
    torch.set_num_threads(args.threads)
    from torchrl_marl_attack.envs.tasks import make_task_env
    from torchrl_marl_attack.evaluation import evaluate
    from torchrl_marl_attack.modules import RandomLegalPolicy

    env = make_task_env(args.task, num_envs=args.episodes, seed=args.seed, stream=args.stream,
                        max_steps=args.max_steps, **kwargs)
    summary = evaluate(env, RandomLegalPolicy(seed=args.seed)).summary()
    print(json.dumps({"task": args.task, "kwargs": kwargs, "seed": args.seed, "stream": args.stream, **summary}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
