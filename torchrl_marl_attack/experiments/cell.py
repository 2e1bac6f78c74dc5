"""One cell of a robustness evaluation: an attack spec played over N seeded battles, summarised.

:func:`evaluate_attack` is what ``recipes/evaluate.py`` runs and what every cell of a
grid runs: a team checkpoint, an :class:`~torchrl_marl_attack.attacks.AttackSpec`, a
number of battles from one seed stream; it returns the summary (win rate, return,
their intervals; for observation attacks the crafter's success and perturbation sizes,
and a histogram of the per-step L1 for figures) as plain JSON-ready data.

    >>> from torchrl_marl_attack.attacks import AttackSpec
    >>> from torchrl_marl_attack.experiments import evaluate_attack
    >>> s = evaluate_attack(AttackSpec("direct", target="lw"), "pretrained:qmix_2s3z", episodes=8, seed=0)
    >>> sorted(k for k in ("win_rate", "mean_return", "seeds") if k in s)
    ['mean_return', 'seeds', 'win_rate']
"""

from __future__ import annotations

import time

import torch

from torchrl_marl_attack.attacks import AttackSpec, build_attack_policy
from torchrl_marl_attack.attacks.spec import check_victim
from tensordict.nn import TensorDictSequential

from torchrl_marl_attack.defences.defence import Defence, flag_summary
from torchrl_marl_attack.defences.detector import FLAG_KEY
from torchrl_marl_attack.envs.maps import get_map
from torchrl_marl_attack.evaluation import evaluate
from torchrl_marl_attack.evaluation.evaluate import EvaluationResult
from torchrl_marl_attack.pretrained import env_for_team, trained_enemy_ai
from torchrl_marl_attack.teams.resolve import team_source
from torchrl_marl_attack.seeding import check_stream, seed_record
from torchrl_marl_attack.utils import keep_freed_memory

__all__ = ["evaluate_attack", "positive_int", "L1_HIST_MAX", "L1_HIST_BIN"]

L1_HIST_MAX, L1_HIST_BIN = 70.0, 0.5  # the summary's histogram of the L1 perturbation per attacked step


def positive_int(value, name: str) -> int:
    """``value`` if it is an integer >= 1, else a ValueError naming it."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return value


def evaluate_attack(spec: AttackSpec, team, *, task=None, episodes: int = 1000, parallel: int | None = None,
                    seed: int = 0, stream: str | None = "report", device="cpu", threads: int | None = None,
                    map_name: str | None = None, enemy_ai: str | None = None, defence=None,
                    progress: bool = False, return_records: bool = False):
    """Plays ``spec`` with ``team`` over ``episodes`` battles; returns the summary.

    Every setting is checked before a network is loaded or a battle played; a team given as a module
    is checked against the env (its keys, the shape of its scores) before the first battle.

    Args:
        spec: the attack (a dict is read with :meth:`AttackSpec.from_dict`).
        team: any form of ``team=`` (:mod:`torchrl_marl_attack.teams.resolve`): a team ``.safetensors``
            path or ``"pretrained:NAME"``; a TorchRL / tensordict policy module (with ``task``); a
            :class:`~torchrl_marl_attack.teams.TeamProtocol`; or ``{factory, weights, task, ...}``.
        task: the task a team given as a module plays: a name (``"vmas:navigation"``) or
            ``{"name", "max_steps", "kwargs"}`` (the arguments of :func:`~torchrl_marl_attack.envs.make_task_env`).
        episodes: battles; ``parallel`` of them at once (default: all).
        seed, stream: the battles are those of ``seed`` in seed stream ``stream``
            (:mod:`torchrl_marl_attack.seeding`; None: the raw seed, as in 0.2).
        device: where battles and networks run. ``threads``: torch's CPU threads (None: unchanged). Like the
            training loops, it sets the process to keep freed memory (:func:`~torchrl_marl_attack.utils.keep_freed_memory`).
        map_name, enemy_ai: default the team's map and the scripted AI it was trained against
            (a team of another task than the battle plays the task it was trained on: these are refused).
        defence: a :class:`~torchrl_marl_attack.defences.Defence` (or its dict) that the team runs behind
            the attacked policy: a detector (and its quarantine; none against direct control, whose
            attacker owns the actuator); the summary adds ``defence``, ``flagged_rate`` and
            ``victim_flagged_rate`` (battles with an agent, the victim, flagged at some step).

    The summary has ``win_rate`` only where the task has a win (the battle), survival only where
    the no-op rule holds; ``task`` records which (``has_win``, ``noop_means_dead``). It is computed from the
    per-battle records (:meth:`~torchrl_marl_attack.evaluation.EvaluationResult.battle_records`, with a defence
    also ``flagged`` [N, n_agents]); ``return_records=True`` returns ``(summary, records)``, the records as the
    grid writes them (``battles.npz`` beside each cell's ``results.json``).
    """
    if not isinstance(spec, AttackSpec):
        spec = AttackSpec.from_dict(spec)
    defence = Defence.from_dict(defence)
    episodes = positive_int(episodes, "episodes")
    parallel = min(positive_int(episodes if parallel is None else parallel, "parallel"), episodes)
    stream = None if stream is None else check_stream(stream)
    seeds = seed_record(stream, seed) if stream is not None else {"stream": None, "seed": seed, "battle_seed": seed}
    if threads is not None:
        torch.set_num_threads(positive_int(threads, "threads"))
    keep_freed_memory()  # the crafters' temporaries reuse freed memory (see its docstring)
    source = team_source(team, task=task)
    team_meta = source.metadata
    if ((team_meta.get("task") or {}).get("kwargs") or {}).get("continuous_actions"):
        raise ValueError(f"{source.label} has continuous actions: the discrete attacks (scores over a set of actions) "
                         f"do not apply; evaluate it with attacks.continuous.evaluate_continuous_attack")
    if team_meta.get("task") is None:  # the battle: another map or scripted AI may be asked for
        map_name, enemy_ai = map_name or team_meta["map"], enemy_ai or trained_enemy_ai(team_meta)
        n_agents = get_map(map_name).n_agents  # an unknown map is refused here
    elif map_name not in (None, team_meta["map"]):
        raise ValueError(f"map_name applies to the combat battle only; {source.label} was trained on {team_meta['map']!r}")
    elif spec.threat == "absent":
        raise ValueError(f"threat model 'absent' needs the combat battle (an agent dead from the start); "
                         f"{source.label} plays {team_meta['map']!r}")
    else:  # another task: env_for_team refuses the battle's options (enemy_ai)
        map_name, n_agents = team_meta["map"], team_meta.get("qnet", {}).get("n_agents")
    victim = check_victim(spec.victim, n_agents)
    absent = (victim,) if spec.threat == "absent" else ()
    env = env_for_team({**team_meta, "map": map_name}, num_envs=parallel, device=device, seed=seed, stream=stream,
                       absent_agents=absent, enemy_ai=enemy_ai)
    victim = check_victim(spec.victim, env.n_agents)
    loaded = source.load(env=env, device=device)  # refuses a team of another map, keys or sizes
    watch = None if defence is None else defence.build(env, threat=spec.threat, device=device)  # foreign: refused
    detector = getattr(watch, "detector", watch)  # the quarantine's detector, or the detector itself
    policy = build_attack_policy(spec, loaded, env, device=device, detector=detector)  # spec.aware reads it
    policy = policy if watch is None else TensorDictSequential(policy, watch)
    start = time.perf_counter()
    result = evaluate(loaded.wrap_env(env), policy, episodes=episodes, progress=progress,
                      record=[FLAG_KEY] if defence is not None else ())
    records = result.battle_records()
    if defence is not None:
        records["flagged"] = result.records[FLAG_KEY].any(1).numpy()  # [N, n_agents]: flagged at some step
    summary = EvaluationResult.from_battle_records(records).summary()  # the summary is the records'
    if defence is not None:
        summary.update(defence=defence.to_dict(), **flag_summary(torch.as_tensor(records["flagged"])[:, None],
                                                                 None if spec.threat == "none" else victim))
    if result.attack:  # the distribution of the perturbation per attacked step, for figures
        l1 = torch.as_tensor(records["step/l1"]).double()
        edges = torch.arange(0, L1_HIST_MAX + L1_HIST_BIN / 2, L1_HIST_BIN, dtype=torch.float64)
        counts = torch.histc(l1[l1 < L1_HIST_MAX], bins=len(edges) - 1, min=0, max=L1_HIST_MAX)
        summary["l1_histogram"] = {"edges": edges.tolist(), "counts": counts.long().tolist(),
                                   "above": int((l1 >= L1_HIST_MAX).sum())}
    summary.update(checkpoint=source.label, map=map_name, enemy_ai=enemy_ai,
                   task={"has_win": env.task.has_win, "noop_means_dead": env.task.noop_means_dead}, seed=int(seed), device=str(device),
                   stream=stream, seeds=seeds, attack=spec.threat, target=spec.target, victim=victim,
                   crafter=spec.crafter, crafter_options=dict(spec.crafter_options) if spec.threat == "perturb" else None,
                   **({"access": spec.access, "access_options": dict(spec.access_options)}
                      if spec.access != "white_box" else {}),
                   **({"timing": spec.timing, "timing_options": dict(spec.timing_options)}
                      if spec.timing != "every" else {}),
                   wall_s=time.perf_counter() - start)
    return (summary, records) if return_records else summary
