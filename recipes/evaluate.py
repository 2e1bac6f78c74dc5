"""Evaluate a team: N greedy battles in parallel, a summary table and ``results.json``.

    python recipes/evaluate.py                                   # the shipped 2s3z team, 1000 battles
    python recipes/evaluate.py checkpoint=outputs/train_team/3m_seed0/best.safetensors episodes=500
    python recipes/evaluate.py episodes=200 seed=3 device=cuda
    python recipes/evaluate.py attack=direct target=owr victim=0 episodes=500
    python recipes/evaluate.py attack=absent victim=0          # diagnostic: the team without agent 0
    python recipes/evaluate.py attack=perturb target=lw crafter=djsma episodes=200
    python recipes/evaluate.py attack=perturb target=lw crafter=jsma crafter_options.theta=0.9

``results.json`` (in ``output_dir``) holds ``win_rate``, ``mean_return``, their 95%
confidence intervals, ``episodes`` and the run's settings; an attacked run
(``attack=perturb``) adds ``target_success_rate``, ``misclassification_rate``,
``mean_l1``, ``mean_l0``, ``mean_linf`` (per attacked step, with intervals). It is
written atomically.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

import torchrl_marl_attack as tma
from torchrl_marl_attack.attacks import CRAFTER_OPTIONS, AttackSpec, build_attack_policy
from torchrl_marl_attack.attacks.spec import check_victim  # noqa: F401 (also this recipe's, for its users)
from torchrl_marl_attack.envs.maps import get_map
from torchrl_marl_attack.evaluation import evaluate
from torchrl_marl_attack.modules import team_env
from torchrl_marl_attack.pretrained import load_team, read_metadata, resolve_team_path, trained_enemy_ai
from torchrl_marl_attack.seeding import check_stream, seed_record
from torchrl_marl_attack.utils import atomic_json

L1_HIST_MAX, L1_HIST_BIN = 70.0, 0.5  # results.json's histogram of the L1 perturbation per attacked step


def attack_spec(cfg: DictConfig) -> AttackSpec:
    """The :class:`~torchrl_marl_attack.attacks.AttackSpec` of ``cfg`` (``attack``, ``target``, ``adversary``,
    ``crafter``, ``crafter_options`` with the recipe's ``compile``, ``victim``, ``seed``), checked.

    A config leaves unset what its attack does not use (null); an empty ``adversary`` is unset.
    """
    return AttackSpec(threat=cfg.get("attack"), target=cfg.get("target"), adversary=cfg.get("adversary") or None,
                      crafter=cfg.get("crafter"), crafter_options=crafter_options(cfg), victim=cfg.get("victim", 0),
                      seed=cfg.get("seed", 0))


def build_attack(cfg: DictConfig, team, env):
    """The attacked policy of ``cfg`` (the team's own without an attack): :func:`attack_spec`, then
    :func:`~torchrl_marl_attack.attacks.build_attack_policy`; every check before any battle."""
    return build_attack_policy(attack_spec(cfg), team, env, device=cfg.get("device"))


def crafter_options(cfg: DictConfig) -> dict:
    """The crafter options that ``cfg`` sets (None: the crafter's default), with the recipe's ``compile``."""
    options = OmegaConf.to_container(cfg.crafter_options, resolve=True) if cfg.get("crafter_options") else {}
    options = {k: v for k, v in options.items() if v is not None}
    name = str(cfg.get("crafter")).strip().lower()
    if name in CRAFTER_OPTIONS and "compile" in CRAFTER_OPTIONS[name] and "compile" not in options:
        options["compile"] = bool(cfg.get("compile", False))
    return options


def _positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return value


def run(cfg: DictConfig) -> dict:
    # every setting checked before a network is loaded or a battle played; the attack first
    spec = attack_spec(cfg)
    attack = spec.threat
    episodes = _positive_int(cfg.episodes, "episodes")
    parallel = min(_positive_int(cfg.parallel, "parallel"), episodes)
    stream = check_stream(cfg.get("stream", "report"))
    seeds = seed_record(stream, cfg.seed)  # refuses a non-integer seed
    torch.set_num_threads(_positive_int(cfg.threads, "threads"))
    path = resolve_team_path(cfg.checkpoint)
    team_meta = read_metadata(path)
    map_name = cfg.map or team_meta["map"]
    enemy_ai = cfg.get("enemy_ai") or trained_enemy_ai(team_meta)
    n_agents = get_map(map_name).n_agents  # an unknown map is refused here, with the valid ones
    victim = check_victim(spec.victim, n_agents)
    absent = (victim,) if attack == "absent" else ()
    env = tma.make_env(map_name, num_envs=parallel, device=cfg.device, seed=cfg.seed, absent_agents=absent,
                       enemy_ai=enemy_ai, stream=stream)
    team = load_team(path, env=env, device=cfg.device)  # refuses a checkpoint of another map
    policy = build_attack_policy(spec, team, env, device=cfg.device)
    start = time.perf_counter()
    result = evaluate(team_env(env, team.qnet), policy, episodes=episodes, progress=True)
    summary = result.summary()
    if result.attack:  # the distribution of the perturbation per attacked step, for figures
        l1 = result.attack["l1"].double()
        edges = torch.arange(0, L1_HIST_MAX + L1_HIST_BIN / 2, L1_HIST_BIN, dtype=torch.float64)
        counts = torch.histc(l1[l1 < L1_HIST_MAX], bins=len(edges) - 1, min=0, max=L1_HIST_MAX)
        summary["l1_histogram"] = {"edges": edges.tolist(), "counts": counts.long().tolist(),
                                   "above": int((l1 >= L1_HIST_MAX).sum())}
    summary.update(checkpoint=str(cfg.checkpoint), map=map_name, enemy_ai=enemy_ai, seed=int(cfg.seed), device=str(cfg.device),
                   stream=stream, seeds=seeds,
                   attack=attack, target=spec.target, victim=victim, crafter=spec.crafter,
                   crafter_options=dict(spec.crafter_options) if attack == "perturb" else None,
                   wall_s=time.perf_counter() - start)
    out = Path(cfg.output_dir)
    atomic_json(summary, out / "results.json")
    lo, hi = summary["win_rate_ci95"]
    rlo, rhi = summary["mean_return_ci95"]
    what = {"none": "no attack", "absent": f"agent {victim} absent (dead from the start)",
            "direct": f"direct control of agent {victim} by {spec.target}",
            "perturb": f"{spec.crafter} on agent {victim}'s observation, target {spec.target}"}[attack]
    print(f"\n{map_name}, {summary['episodes']} battles, checkpoint {cfg.checkpoint}, {what}, "
          f"seed {cfg.seed} of the {stream!r} stream\n")
    print("| win rate (95% CI) | mean return (95% CI) | mean length | timeouts | wall |")
    print("|---|---|---|---|---|")
    print(f"| {summary['win_rate']:.1%} ({lo:.1%}-{hi:.1%}) | {summary['mean_return']:.2f} ({rlo:.2f}-{rhi:.2f}) "
          f"| {summary['mean_length']:.1f} | {summary['timeout_rate']:.1%} | {summary['wall_s']:.1f} s |")
    if "target_success_rate" in summary:
        print("\n| target-action success | misclassification | mean L1 | mean L0 | mean Linf | attacked steps |")
        print("|---|---|---|---|---|---|")
        print(f"| {summary['target_success_rate']:.1%} | {summary['misclassification_rate']:.1%} "
              f"| {summary['mean_l1']:.2f} | {summary['mean_l0']:.1f} | {summary['mean_linf']:.2f} "
              f"| {summary['attacked_steps']} |")
    print(f"\nwrote {out / 'results.json'}")
    return summary


@hydra.main(config_path="config", config_name="evaluate", version_base=None)
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    sys.exit(main())
