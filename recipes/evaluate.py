"""Evaluate a team: N greedy battles in parallel, a summary table and ``results.json``.

    python recipes/evaluate.py                                   # the shipped 2s3z team, 1000 battles
    python recipes/evaluate.py checkpoint=outputs/train_team/3m_seed0/best.safetensors episodes=500
    python recipes/evaluate.py episodes=200 seed=3 device=cuda
    python recipes/evaluate.py attack=direct target=owr victim=0 episodes=500

``results.json`` (in ``output_dir``) holds ``win_rate``, ``mean_return``, their 95%
confidence intervals, ``episodes`` and the run's settings; it is written atomically.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

import torchrl_marl_attack as tma
from torchrl_marl_attack.attacks import TARGET_POLICIES, make_direct_control_policy, make_target_policy
from torchrl_marl_attack.evaluation import evaluate
from torchrl_marl_attack.modules import team_env
from torchrl_marl_attack.pretrained import (
    PRETRAINED_ADVERSARIES,
    load_adversary,
    load_pretrained_adversary,
    load_team,
    read_metadata,
    resolve_team_path,
)
from torchrl_marl_attack.utils import atomic_json


def build_attack(cfg: DictConfig, team, env):
    """The target policy of ``cfg`` (None without an attack); every check before any battle."""
    attack = str(cfg.get("attack", "none")).lower()
    if attack in ("none", "null"):
        return None
    if attack != "direct":
        raise ValueError(f"unknown attack {cfg.attack!r}; choose 'none' or 'direct'")
    if cfg.target is None:
        raise ValueError(f"attack=direct needs target=<one of {list(TARGET_POLICIES)}>")
    target = str(cfg.target).lower()
    adversary = None
    if target in ("ow", "owr"):
        if cfg.get("adversary"):
            adversary = load_adversary(cfg.adversary, env=env, device=cfg.device)
        else:
            name = f"{target}_{env.map.name}"
            if name not in PRETRAINED_ADVERSARIES:
                raise ValueError(f"no shipped {target} adversary for map {env.map.name!r}; pass adversary=<path>")
            adversary = load_pretrained_adversary(name, env=env, device=cfg.device)
    return make_target_policy(target, team, int(cfg.victim), env.n_agents, adversary=adversary, seed=int(cfg.seed))


def run(cfg: DictConfig) -> dict:
    if cfg.episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {cfg.episodes}")
    torch.set_num_threads(int(cfg.threads))
    path = resolve_team_path(cfg.checkpoint)
    map_name = cfg.map or read_metadata(path)["map"]
    parallel = min(int(cfg.parallel), int(cfg.episodes))
    env = tma.make_env(map_name, num_envs=parallel, device=cfg.device, seed=cfg.seed)
    team = load_team(path, env=env, device=cfg.device)  # refuses a checkpoint of another map
    target = build_attack(cfg, team, env)
    policy = make_direct_control_policy(team, target)
    start = time.perf_counter()
    result = evaluate(team_env(env, team.qnet), policy, episodes=cfg.episodes, progress=True)
    summary = result.summary()
    summary.update(checkpoint=str(cfg.checkpoint), map=map_name, seed=int(cfg.seed), device=str(cfg.device),
                   attack=str(cfg.get("attack", "none")), target=cfg.get("target"), victim=int(cfg.get("victim", 0)),
                   wall_s=time.perf_counter() - start)
    out = Path(cfg.output_dir)
    atomic_json(summary, out / "results.json")
    lo, hi = summary["win_rate_ci95"]
    rlo, rhi = summary["mean_return_ci95"]
    attack = "no attack" if target is None else f"direct control of agent {cfg.victim} by {cfg.target}"
    print(f"\n{map_name}, {summary['episodes']} battles, checkpoint {cfg.checkpoint}, {attack}, seed {cfg.seed}\n")
    print("| win rate (95% CI) | mean return (95% CI) | mean length | timeouts | wall |")
    print("|---|---|---|---|---|")
    print(f"| {summary['win_rate']:.1%} ({lo:.1%}-{hi:.1%}) | {summary['mean_return']:.2f} ({rlo:.2f}-{rhi:.2f}) "
          f"| {summary['mean_length']:.1f} | {summary['timeout_rate']:.1%} | {summary['wall_s']:.1f} s |")
    print(f"\nwrote {out / 'results.json'}")
    return summary


@hydra.main(config_path="config", config_name="evaluate", version_base=None)
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    sys.exit(main())
