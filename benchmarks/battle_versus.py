"""The battle step of this checkout against another commit's, side by side in one process.

    python benchmarks/battle_versus.py HEAD                     # the working tree against the last commit
    python benchmarks/battle_versus.py ac22495 --num-envs 16 1024 4096

Loads ``torchrl_marl_attack/envs/battle.py`` and ``observations.py`` of REF (``git show``) as modules of
their own, next to this checkout's, and plays the same 2s3z battles with both from the same generator
states, alternating which goes first each step: one torch thread, uniformly random legal actions,
finished battles reset in place, then the action mask, the observations and the global state of every
battle (what ``CombatEnv`` computes per step, without TorchRL's tensordict work around it; through
``observations.features`` where the module has it, as the env does). Prints the
median ms per step of each, their ratio, and whether every observation and state was bit for bit the
same (exit 1 if not). REF's battle.py must import nothing of the package but ``envs.maps`` and
``envs.units`` (true up to at least ac22495).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import subprocess
import sys
import tempfile
import time

import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from torchrl_marl_attack.envs import battle as new_battle, observations as new_observations  # noqa: E402
from torchrl_marl_attack.modules.heuristic import sample_legal  # noqa: E402


def _load(name: str, source: str, folder: str):
    path = os.path.join(folder, f"{name}.py")
    with open(path, "w") as f:
        f.write(source)
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def load_reference(ref: str, folder: str):
    """REF's battle and observations modules, the latter importing the former."""
    def show(path):
        return subprocess.run(["git", "show", f"{ref}:{path}"], capture_output=True, text=True, check=True,
                              cwd=ROOT).stdout
    battle = _load("reference_battle", show("torchrl_marl_attack/envs/battle.py"), folder)
    source = show("torchrl_marl_attack/envs/observations.py")
    source = source.replace("from torchrl_marl_attack.envs.battle import", "from reference_battle import")
    return battle, _load("reference_observations", source, folder)


def one_step(observations, battle, generator):
    actions = sample_legal(battle.action_mask(), generator)
    battle.step(actions, validate=False)
    if battle.finished.any():
        battle.reset(battle.finished)
    if hasattr(observations, "features"):  # since session 18: the three from shared unit-major intermediates
        return observations.features(battle, True, True)
    dist = battle.distances()
    mask = battle.action_mask(dist)
    return mask, observations.observe(battle, True, True, dist=dist, mask=mask), observations.global_state(battle)


def compare(reference, num_envs: int, steps: int, map_name: str = "2s3z") -> dict:
    sides = []
    for battle_module, observations in (reference, (new_battle, new_observations)):
        battle = battle_module.Battle(map_name, batch_size=num_envs, seed=0)
        battle.reset()
        sides.append((observations, battle, torch.Generator().manual_seed(1)))
    times, same = ([], []), True
    for i in range(steps):
        outputs = [None, None]
        for k in ((0, 1) if i % 2 else (1, 0)):
            start = time.perf_counter()
            outputs[k] = one_step(*sides[k])
            times[k].append(time.perf_counter() - start)
        same &= all(torch.equal(a, b) for a, b in zip(*outputs))
    warm = min(3, steps - 1)
    ref_s, new_s = (statistics.median(t[warm:]) for t in times)
    return {"num_envs": num_envs, "steps": steps, "ref_ms": 1e3 * ref_s, "new_ms": 1e3 * new_s,
            "new_over_ref": new_s / ref_s, "identical": bool(same)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("ref", help="the commit to compare with (e.g. HEAD, ac22495)")
    p.add_argument("--num-envs", type=int, nargs="+", default=[16, 1024, 4096])
    p.add_argument("--steps", type=int, default=None, help="steps per size (default: about 200k battle-steps, >= 30)")
    p.add_argument("--map", default="2s3z")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    ok = True
    with tempfile.TemporaryDirectory() as folder:
        reference = load_reference(args.ref, folder)
        for n in args.num_envs:
            r = compare(reference, n, args.steps or max(30, 200_000 // n), args.map)
            ok &= r["identical"]
            print(f"{n:6d} battles, {r['steps']} steps: {args.ref} {r['ref_ms']:.2f} ms/step, this checkout "
                  f"{r['new_ms']:.2f} ms/step, ratio {r['new_over_ref']:.3f}, identical {r['identical']}", flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
