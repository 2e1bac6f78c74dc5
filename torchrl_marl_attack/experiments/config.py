"""The evaluation recipe's config (``recipes/config/evaluate.yaml``) as a library call.

:func:`run` reads the config's attack into an :class:`~torchrl_marl_attack.attacks.AttackSpec`
(:func:`attack_spec`), runs :func:`~torchrl_marl_attack.experiments.evaluate_attack`, prints the
summary and writes ``results.json``; ``recipes/evaluate.py`` is its Hydra front.

``results.json`` (in ``output_dir``) holds ``win_rate``, ``mean_return``, their 95%
confidence intervals, ``episodes`` and the run's settings; an attacked run
(``attack=perturb``) adds ``target_success_rate``, ``misclassification_rate``,
``mean_l1``, ``mean_l0``, ``mean_linf`` (per attacked step, with intervals). It is
written atomically.
"""

from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig, OmegaConf, open_dict

from torchrl_marl_attack.attacks import CRAFTER_OPTIONS, AttackSpec, build_attack_policy
from torchrl_marl_attack.experiments.cell import evaluate_attack
from torchrl_marl_attack.utils import atomic_json


def compose_config(config_dir, name: str, overrides=()) -> DictConfig:
    """A recipe's config as Hydra composes it (defaults list, config groups such as ``env``,
    ``overrides`` as on the command line), without running the recipe or writing anything.

    Inside a running Hydra app (a recipe calling another's training) the app's own config
    search path serves; elsewhere ``config_dir`` (e.g. ``"recipes/config"``) does.

        >>> cfg = compose_config("recipes/config", "train_team", ["env=vmas_navigation", "seed=3"])
        >>> cfg.env.name, cfg.seed, cfg.output_dir
        ('vmas:navigation', 3, 'outputs/train_team/vmas_navigation_seed3')
    """
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    overrides = [str(o) for o in overrides]
    if GlobalHydra.instance().is_initialized():
        cfg = compose(config_name=name, overrides=overrides)
    else:
        with initialize_config_dir(config_dir=str(Path(config_dir).resolve()), version_base=None):
            cfg = compose(config_name=name, overrides=overrides)
    with open_dict(cfg):
        cfg.pop("hydra", None)
    return cfg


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


def run(cfg: DictConfig) -> dict:
    """:func:`~torchrl_marl_attack.experiments.evaluate_attack` of ``cfg``, printed and written to ``results.json``."""
    spec = attack_spec(cfg)  # every setting checked before a network is loaded or a battle played
    summary = evaluate_attack(spec, cfg.checkpoint, episodes=cfg.episodes, parallel=cfg.parallel, seed=cfg.seed, stream=cfg.get("stream", "report"), device=cfg.device,
                              threads=cfg.threads, map_name=cfg.map, enemy_ai=cfg.get("enemy_ai"),
                              defence=OmegaConf.to_container(cfg.defence, resolve=True) if cfg.get("defence") else None,
                              progress=True)
    attack, victim, map_name, stream = spec.threat, summary["victim"], summary["map"], summary["stream"]
    out = Path(cfg.output_dir)
    atomic_json(summary, out / "results.json")
    rlo, rhi = summary["mean_return_ci95"]
    what = {"none": "no attack", "absent": f"agent {victim} absent (dead from the start)",
            "direct": f"direct control of agent {victim} by {spec.target}",
            "perturb": f"{spec.crafter} on agent {victim}'s observation, target {spec.target}"}[attack]
    print(f"\n{map_name}, {summary['episodes']} battles, checkpoint {cfg.checkpoint}, {what}, "
          f"seed {cfg.seed} of the {stream!r} stream\n")
    win, timeouts = "no win in this task", "not told"  # a task without a win or a truncation (VMAS)
    if "win_rate" in summary:
        lo, hi = summary["win_rate_ci95"]
        win = f"{summary['win_rate']:.1%} ({lo:.1%}-{hi:.1%})"
    if "timeout_rate" in summary:
        timeouts = f"{summary['timeout_rate']:.1%}"
    print("| win rate (95% CI) | mean return (95% CI) | mean length | timeouts | wall |")
    print("|---|---|---|---|---|")
    print(f"| {win} | {summary['mean_return']:.2f} ({rlo:.2f}-{rhi:.2f}) "
          f"| {summary['mean_length']:.1f} | {timeouts} | {summary['wall_s']:.1f} s |")
    if "flagged_rate" in summary:
        victim_flagged = f", the victim in {summary['victim_flagged_rate']:.1%}" if "victim_flagged_rate" in summary else ""
        print(f"\ndefence {summary['defence']}: an agent flagged in {summary['flagged_rate']:.1%} of the battles"
              + victim_flagged)
    if "target_success_rate" in summary:
        print("\n| target-action success | misclassification | mean L1 | mean L0 | mean Linf | attacked steps |")
        print("|---|---|---|---|---|---|")
        print(f"| {summary['target_success_rate']:.1%} | {summary['misclassification_rate']:.1%} "
              f"| {summary['mean_l1']:.2f} | {summary['mean_l0']:.1f} | {summary['mean_linf']:.2f} "
              f"| {summary['attacked_steps']} |")
    print(f"\nwrote {out / 'results.json'}")
    return summary
