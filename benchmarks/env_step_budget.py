"""Where one env step's time goes, against the time a step may take to be 3x SMAX.

    python benchmarks/env_step_budget.py                                  # 1024 and 4096 battles, eager and compiled
    python benchmarks/env_step_budget.py --num-envs 1024 --battle compiled --baseline smax --ratio 3

``benchmarks/env_throughput.py`` says how fast the env runs; this says what each part of a step
costs, so that a speed goal can be checked against what is left to cut. It steps ``CombatEnv``
the way the collectors do (``env.step_and_maybe_reset`` with random legal actions, the battles
staggered in age as in ``env_throughput.py``) and times, inside that loop:

* ``policy``: the random legal actions (``sample_legal``, also inside SMAX's timed loop);
* ``check``: the action check (``validate_actions=True``, the default);
* ``rules``: ``Battle.step``, the battle's rules (eager or ``compile_battle=True``);
* ``refresh``: the observations, masks and state after the step (``CombatScenario._refresh``);
* ``reset``: the partial reset of finished battles (``CombatScenario.reset_where``);
* ``rest``: everything else of ``step_and_maybe_reset``: TorchRL's own work (the step's and
  the reset's TensorDicts, ``step_mdp``, the done checks) and the env's ``_step`` around the
  parts above.

It also steps a **floor env**: an ``EnvBase`` with the same specs whose ``_step`` does no work
at all (it returns the same preallocated tensors in the same keys, never done), under the same
random legal policy. Its time per step is what TorchRL's ``step_and_maybe_reset`` and the policy
cost for this batch before any battle is simulated: no battle rewrite that stays a TorchRL env
in this key layout goes below it. With ``--baseline smax`` it times SMAX at the same sizes in the
same run (``benchmarks/smax_baseline.py`` in a subprocess) and prints the time per step that
``--ratio`` times SMAX's env-steps/s allows, beside the floor.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import torch
from tensordict import TensorDict
from torchrl.envs import EnvBase

_HERE = os.path.dirname(os.path.abspath(__file__))
_ROOT = os.path.dirname(_HERE)
for path in (_ROOT, _HERE):
    if path not in sys.path:
        sys.path.insert(0, path)

import torchrl_marl_attack as tma  # noqa: E402
from env_throughput import ACTION_KEY, MASK_KEY, _stagger  # noqa: E402  (same staggering as the throughput)
from torchrl_marl_attack.modules.heuristic import sample_legal  # noqa: E402

PARTS = ("policy", "check", "rules", "refresh", "reset", "rest")


class FloorEnv(EnvBase):
    """The specs of a real env, and a step that does nothing: TorchRL's own cost of a step."""

    _batch_locked = True

    def __init__(self, like: EnvBase):
        super().__init__(device=like.device, batch_size=like.batch_size)
        self.observation_spec = like.observation_spec.clone()
        self.action_spec = like.action_spec.clone()
        self.reward_spec = like.reward_spec.clone()
        self.done_spec = like.done_spec.clone()
        template = like.reset()
        self._agents = template.get("agents").select("observation", "action_mask").clone()
        self._state = template.get("state").clone()
        self._won = template.get("battle_won").clone()
        shape = (*like.batch_size, 1)
        self._reward = torch.zeros(shape, device=like.device)
        self._false = torch.zeros(shape, dtype=torch.bool, device=like.device)

    def _observation(self):
        # a new TensorDict of the same tensors each step, as CombatEnv builds one from its caches
        return self._agents.copy(), self._state, self._won

    def _reset(self, tensordict=None, **kwargs):
        agents, state, won = self._observation()
        return self._td(agents, state, won, reward=False)

    def _step(self, tensordict):
        agents, state, won = self._observation()
        return self._td(agents, state, won, reward=True)

    def _td(self, agents, state, won, reward):
        out = {"agents": agents, "state": state, "battle_won": won, "done": self._false, "terminated": self._false,
               "truncated": self._false}
        if reward:
            out["reward"] = self._reward
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _set_seed(self, seed):
        pass


def _timed(clock: dict, name: str, fn):
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            clock[name] += time.perf_counter() - start
    return wrapper


def _loop(env, td, steps: int, generator, clock: dict):
    policy = _timed(clock, "policy", sample_legal)
    start = time.perf_counter()
    for _ in range(steps):
        td.set(ACTION_KEY, policy(td.get(MASK_KEY), generator))
        _, td = env.step_and_maybe_reset(td)
    return td, time.perf_counter() - start


def measure(env, steps: int, warmup: int, seed: int, instrument: bool) -> dict:
    """ms per step of each part (``instrument``: the real env's parts wrapped in timers)."""
    clock = dict.fromkeys(PARTS, 0.0)
    generator = torch.Generator(device=env.device).manual_seed(seed)
    env.set_seed(seed)
    td = env.reset()
    if instrument:
        _stagger(env, generator)
        sc = env.scenario
        env._check_actions = _timed(clock, "check", env._check_actions)
        env.battle.step = _timed(clock, "rules", env.battle.step)
        sc._refresh = _timed(clock, "refresh", sc._refresh)
        sc.reset_where = _timed(clock, "reset", sc.reset_where)
    td, _ = _loop(env, td, warmup, generator, clock)  # compiles a compiled battle, settles the caches
    clock.update(dict.fromkeys(PARTS, 0.0))
    td, seconds = _loop(env, td, steps, generator, clock)
    clock["rest"] = seconds - sum(clock[p] for p in PARTS if p != "rest")
    out = {p: 1e3 * clock[p] / steps for p in PARTS}
    out["total"] = 1e3 * seconds / steps
    out["env_steps_per_s"] = env.batch_size.numel() * steps / seconds
    return out


def smax_steps_per_s(args) -> dict[int, float]:
    script = os.path.join(_HERE, "smax_baseline.py")
    proc = subprocess.run([args.baseline_python, script, "--map", args.map, "--num-envs", *map(str, args.num_envs),
                           "--seconds", "2", "--threads", "1", "--seed", str(args.seed), "--json"],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "the SMAX baseline failed")
    rows = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    return {r["num_envs"]: r["env_steps_per_s"] for r in rows}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog=__doc__.split("\n", 1)[1])
    parser.add_argument("--map", default="2s3z", help=f"one of {sorted(tma.MAPS)}")
    parser.add_argument("--num-envs", type=int, nargs="+", default=[1024, 4096])
    parser.add_argument("--battle", nargs="+", choices=["eager", "compiled"], default=["eager", "compiled"])
    parser.add_argument("--steps", type=int, default=60, help="timed steps per configuration")
    parser.add_argument("--warmup", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--baseline", choices=["smax"], default=None)
    parser.add_argument("--baseline-python", default=sys.executable)
    parser.add_argument("--ratio", type=float, default=3.0, help="the goal, as a multiple of SMAX's env-steps/s")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if args.map not in tma.MAPS:
        parser.error(f"--map {args.map!r}: valid maps are {sorted(tma.MAPS)}")
    if any(n < 1 for n in args.num_envs) or args.steps < 1 or args.warmup < 1 or args.ratio <= 0:
        parser.error("--num-envs, --steps and --warmup must be >= 1, --ratio > 0")
    torch.set_num_threads(1)

    rows = []
    for n in args.num_envs:
        for battle in args.battle:
            env = tma.make_env(args.map, num_envs=n, seed=args.seed, compile_battle=battle == "compiled")
            rows.append({"num_envs": n, "env": battle, **measure(env, args.steps, args.warmup, args.seed, True)})
            if battle == args.battle[-1]:
                floor = FloorEnv(env)
                rows.append({"num_envs": n, "env": "floor", **measure(floor, args.steps, args.warmup, args.seed, False)})
            env.close()
    smax = smax_steps_per_s(args) if args.baseline == "smax" else {}
    for r in rows:
        if r["num_envs"] in smax:
            r["smax_env_steps_per_s"] = smax[r["num_envs"]]
            r["goal_ms_per_step"] = 1e3 * r["num_envs"] / (args.ratio * smax[r["num_envs"]])
    if args.json:
        for r in rows:
            print(json.dumps(r))
        return 0
    print(f"map {args.map}, one torch thread, torch {torch.__version__}; ms per step of all battles "
          f"(floor: the same specs and policy, a step that does nothing)")
    print("| battles | env | " + " | ".join(PARTS) + " | total ms | env-steps/s |")
    print("|---" * (len(PARTS) + 4) + "|")
    for r in rows:
        parts = " | ".join("-" if r["env"] == "floor" and p not in ("policy", "rest") else f"{r[p]:.2f}" for p in PARTS)
        print(f"| {r['num_envs']} | {r['env']} | {parts} | {r['total']:.2f} | {r['env_steps_per_s']:,.0f} |")
    for n in args.num_envs:
        if n not in smax:
            continue
        floor = next(r for r in rows if r["num_envs"] == n and r["env"] == "floor")
        goal = floor["goal_ms_per_step"]
        print(f"{n} battles: SMAX {smax[n]:,.0f} env-steps/s; {args.ratio:g}x SMAX allows {goal:.2f} ms per step; "
              f"the floor env takes {floor['total']:.2f} ms ({floor['total'] / goal:.0%} of it), leaving "
              f"{goal - floor['total']:.2f} ms for the rules, observations, masks, state and resets")
    return 0


if __name__ == "__main__":
    sys.exit(main())
