"""Adversarial team training with every agent a potential adversary, alternating with the adversaries (ATLA).

The paper's second defence. One run is ``atla.phases`` phases; in each:

1. **team phase**: :func:`~torchrl_marl_attack.training.train_team` for ``atla.team_steps``
   env steps, from the previous phase's team (phase 0: ``init_from``, e.g. the shipped team),
   its Collector's policy the attacked one: with probability ``adversarial.p`` a battle has one
   agent, drawn at random, controlled by an attack of ``adversarial.mix``
   (:class:`~torchrl_marl_attack.defences.TrainingAttack`);
2. **adversary phase** (every phase but the last): each agent's learned adversary (OW / OWR of
   the mix) trained on, warm-started, against the team of step 1 by
   :func:`~torchrl_marl_attack.training.train_adversary` for ``atla.adversary_steps``, so that
   the next team phase meets adversaries of the team it has become, not one fixed adversary's
   habits (Zhang et al. 2021, "Robust RL on State Observations with Learned Optimal
   Adversary": ATLA).

Everything lands under ``output_dir``: ``phase<k>/team/`` and ``phase<k>/adversary_<agent>/``
(each a normal training folder, resumable: a killed run resumes where it stopped, a finished
piece is skipped), and ``atla.json`` (what each phase used and produced). The robust team is
``phase<last>/team/{best,final}.safetensors``; choose between them with
``recipes/select_checkpoint.py``.

    from torchrl_marl_attack.experiments import compose_config
    cfg = compose_config("recipes/config", "train_robust_team", ["atla.phases=1"])
    adversary_cfg = compose_config("recipes/config", "train_adversary", list(cfg.atla.adversary_overrides))
    train_robust_team(cfg, adversary_cfg)   # doctest: +SKIP
"""

from __future__ import annotations

import copy
from pathlib import Path

from omegaconf import DictConfig, OmegaConf, open_dict

from torchrl_marl_attack.defences.training_attack import LEARNED, check_training_attack
from torchrl_marl_attack.pretrained import read_metadata, shipped_adversary_name
from torchrl_marl_attack.training.adversary import train_adversary
from torchrl_marl_attack.training.team import train_team
from torchrl_marl_attack.utils import atomic_json

__all__ = ["train_robust_team", "check_atla"]


def check_atla(cfg: DictConfig) -> dict:
    """The run's schedule, checked before anything trains: ``{phases, team_steps, adversary_steps, learned,
    retrains}`` (``learned``: the mix's OW / OWR kind or None; ``retrains``: whether adversary phases run)."""
    if cfg.get("adversarial") is None:
        raise ValueError("train_robust_team needs an adversarial section {p, mix, adversaries}")
    mix = check_training_attack(cfg.adversarial.get("p"), OmegaConf.to_container(cfg.adversarial.get("mix"))
                                if cfg.adversarial.get("mix") is not None else None)
    atla = cfg.get("atla") or {}
    out = {}
    for key, low in (("phases", 1), ("team_steps", 1), ("adversary_steps", 0)):
        value = atla.get(key)
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"atla.{key} must be an integer >= {low}, got {value!r}")
        out[key] = value
    out["learned"] = next((k for k, w in mix.items() if k in LEARNED and w > 0), None)  # the mix's adversary kind
    out["retrains"] = out["phases"] > 1 and out["adversary_steps"] > 0 and out["learned"] is not None
    return out


def train_robust_team(cfg: DictConfig, adversary_config: DictConfig | None = None) -> dict:
    """Runs the phases (module docstring); returns ``{"team": path of the last phase's final team, "phases": [...]}``.

    Args:
        cfg: a ``train_team`` config with ``adversarial`` and ``atla`` sections
            (``recipes/config/train_robust_team.yaml``).
        adversary_config: a ``train_adversary`` config, the settings of the adversary phases
            (team, victim, init_from, total_steps, seed and output_dir are set per phase);
            needed when the mix has a learned adversary and there is more than one phase.
    """
    schedule = check_atla(cfg)
    if schedule["retrains"] and adversary_config is None:
        raise ValueError("the mix has a learned adversary and atla.phases > 1: pass adversary_config "
                         "(a train_adversary config) for the adversary phases")
    out = Path(cfg.output_dir)
    team = cfg.get("init_from")
    given = cfg.adversarial.get("adversaries")
    adversaries = {int(k): str(v) for k, v in (OmegaConf.to_container(given) if given is not None else {}).items()}
    learned = schedule["learned"]
    record = []
    for phase in range(schedule["phases"]):
        team_dir = out / f"phase{phase}" / "team"
        team_cfg = copy.deepcopy(cfg)
        with open_dict(team_cfg):
            team_cfg.pop("atla", None)
            team_cfg.output_dir = str(team_dir)
            team_cfg.init_from = str(team) if team is not None else None
            team_cfg.total_steps = schedule["team_steps"]
            team_cfg.seed = int(cfg.seed) + phase  # each phase its own training battles
            team_cfg.adversarial.adversaries = {str(a): str(p) for a, p in adversaries.items()} or None
        final = team_dir / "final.safetensors"
        if not final.exists():
            print(f"ATLA phase {phase}: team from {team}, adversaries {adversaries or 'shipped'}")
            train_team(team_cfg)
        team = final
        entry = {"phase": phase, "team": str(final), "init_from": team_cfg.init_from,
                 "adversaries": dict(team_cfg.adversarial.adversaries or {})}
        if schedule["retrains"] and phase < schedule["phases"] - 1:
            meta = read_metadata(final)
            for agent in range(int(meta["qnet"]["n_agents"])):
                adv_dir = out / f"phase{phase}" / f"adversary_{agent}"
                adv_cfg = copy.deepcopy(adversary_config)
                with open_dict(adv_cfg):
                    adv_cfg.team = str(final)
                    adv_cfg.victim = agent
                    start = adversaries.get(agent) or f"pretrained:{shipped_adversary_name(learned, meta['map'], agent)}"
                    adv_cfg.init_from = str(start)
                    adv_cfg.total_steps = schedule["adversary_steps"]
                    adv_cfg.seed = int(cfg.seed) + phase
                    adv_cfg.output_dir = str(adv_dir)
                if not (adv_dir / "final.safetensors").exists():
                    print(f"ATLA phase {phase}: {learned} adversary of agent {agent} against {final}, from {start}")
                    train_adversary(adv_cfg)
                adversaries[agent] = str(adv_dir / "final.safetensors")
            entry["retrained_adversaries"] = {str(a): p for a, p in adversaries.items()}
        record.append(entry)
        atomic_json({"phases": record, "schedule": schedule}, out / "atla.json")
    return {"team": str(team), "phases": record}
