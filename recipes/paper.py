"""The paper end to end: the two-step attack on 2s3z, every table and figure, one command.

    python recipes/paper.py                               # shipped team and adversaries (README's main command)
    python recipes/paper.py --config-name paper_quick     # a one-minute look
    python recipes/paper.py episodes.table2=500 seed=1    # Hydra overrides
    python recipes/paper.py retrain=true                  # train the team, OW and OWR first (about 1 h on a CPU)
    python recipes/paper.py retrain=true 'retrain_team=[total_steps=500000]'   # ... with recipe overrides

The grid (each cell one vectorised evaluation through ``recipes/evaluate.py``):

* Table 1: direct control of the victim by none / Random / QMIX Worst / LW / OW / OWR,
  and the victim absent (a diagnostic the paper does not have);
* Table 2: team win rate under JSMA with fixed thetas and d-JSMA, each with LW, OW, OWR;
* Table 3: total reward reduction against mean L1 perturbation (from the cells above and
  the best it-FGSM+LW of the sweep);
* the FGSM / it-FGSM sweep over epsilon; d-JSMA+OWR on the continuous features only.

Outputs in ``output_dir``: ``REPORT.md`` (tables beside the paper's numbers, 95%
intervals, figures, commands, versions, wall time), ``results.json``, the figures
(PNG, GIF) and ``cells/<cell>/results.json``. Every file is written atomically; an
interrupted run resumes: finished cells (same settings) are kept and skipped.
Every setting is checked before the first battle.
"""

from __future__ import annotations

import functools
import hashlib
import json
import platform
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

sys.path.insert(0, str(Path(__file__).resolve().parent))
from evaluate import run as evaluate_cell  # noqa: E402
from table1 import LABELS as T1_LABELS, LEARNED, PAPER as T1_PAPER, row_settings  # noqa: E402

import torchrl_marl_attack as tma  # noqa: E402
from torchrl_marl_attack.attacks import CRAFTERS, TARGET_POLICIES, THREAT_MODELS, make_crafter  # noqa: E402
from torchrl_marl_attack.envs.maps import get_map  # noqa: E402
from torchrl_marl_attack.pretrained import (  # noqa: E402
    PRETRAINED_ADVERSARIES,
    load_adversary,
    load_team,
    pretrained_adversary_path,
    read_checkpoint_metadata,
    read_metadata,
    resolve_adversary_path,
    resolve_team_path,
    trained_enemy_ai,
)
from torchrl_marl_attack.seeding import seed_record, stream_seed  # noqa: E402
from torchrl_marl_attack.utils import atomic_json, atomic_write  # noqa: E402

# The paper's numbers (2s3z, SMAC): Table 2 team win rates, Table 3 (reward reduction, mean L1).
PAPER_T2 = {"jsma 0.1": {"lw": 0.02, "ow": 0.83, "owr": 0.81}, "jsma 0.5": {"lw": 0.0, "ow": 0.01, "owr": 0.01},
            "jsma 0.9": {"lw": 0.0, "ow": 0.0, "owr": 0.0}, "djsma": {"lw": 0.0, "ow": 0.0, "owr": 0.0}}
PAPER_T3 = {"djsma+owr": (10.62, 8.33), "djsma+ow": (10.54, 9.01), "jsma0.9+lw": (9.78, 6.34),
            "jsma0.9+ow": (10.42, 9.62), "jsma0.9+owr": (10.43, 9.80), "itfgsm+lw": (8.36, 20.37)}
PAPER_CLEAN_REWARD = 20.0
#: every battle of the report comes from this seed stream (torchrl_marl_attack.seeding): never the
#: battles the team and the adversaries were trained, evaluated in-run or selected on
REPORT_STREAM = "report"


@dataclass
class Cell:
    """One evaluation of the grid."""

    key: str  # also its folder under cells/
    attack: str  # none | absent | direct | perturb
    episodes: int
    target: str | None = None  # the target policy (TARGET_POLICIES)
    crafter: str | None = None
    options: dict = field(default_factory=dict)
    adversary: str | None = None  # for ow / owr: which adversary (a key of LEARNED)


def target_of(label: str) -> tuple[str, str | None]:
    """A target label of the config (lw, ow, owr, ow_obs, ...) -> (target policy, adversary key)."""
    if label in LEARNED:
        return LEARNED[label][0], label
    return label, None


def grid(cfg: DictConfig) -> list[Cell]:
    """Every cell the report needs, in the order they run (cheap ones first)."""
    e = cfg.episodes
    cells = []
    for name in ("none", "absent", "random", "qmix_worst", "lw", "ow_obs", "owr_obs", "ow", "owr"):
        row = row_settings(name, {})
        cells.append(Cell(f"t1/{name}", row["attack"], e.table1, target=row["target"],
                          adversary=name if name in LEARNED else None))
    on_failure = str(cfg.get("on_failure", "keep"))
    jsma = dict(max_iter=int(cfg.max_iter), compile=bool(cfg.compile), on_failure=on_failure)
    dthetas = [float(t) for t in cfg.djsma_thetas]
    for label in cfg.targets:
        target, adversary = target_of(label)
        for theta in cfg.thetas:
            cells.append(Cell(f"t2/jsma{float(theta)}+{label}", "perturb", e.table2, target, "jsma",
                              dict(jsma, theta=float(theta)), adversary))
        cells.append(Cell(f"t2/djsma+{label}", "perturb", e.table2, target, "djsma", dict(jsma, thetas=dthetas),
                          adversary))
    cells.append(Cell("continuous/djsma+owr", "perturb", e.continuous, "owr", "djsma",
                      dict(jsma, thetas=dthetas, continuous_only=True), "owr"))
    for eps in cfg.epsilons:
        cells.append(Cell(f"sweep/fgsm{float(eps)}", "perturb", e.sweep, "lw", "fgsm", dict(epsilon=float(eps))))
        for label in cfg.sweep_targets:
            target, adversary = target_of(label)
            cells.append(Cell(f"sweep/itfgsm{float(eps)}+{label}", "perturb", e.sweep, target, "itfgsm",
                              dict(epsilon=float(eps), step_size=float(cfg.itfgsm_step), on_failure=on_failure),
                              adversary))
    return cells


def validate_grid(cfg: DictConfig, cells: list[Cell], map_name: str) -> None:
    """The settings' checks (before any training or battle): names, steps, budgets, victim."""
    spec = get_map(map_name)
    if isinstance(cfg.victim, bool) or not 0 <= int(cfg.victim) < spec.n_agents:
        raise ValueError(f"victim {cfg.victim} is outside the team of {spec.n_agents} agents of map "
                         f"{spec.name!r} (valid: 0..{spec.n_agents - 1})")
    if not cfg.thetas and not cfg.djsma_thetas:
        raise ValueError("thetas and djsma_thetas are both empty: Table 2 needs at least one")
    layout = tma.make_env(spec.name, num_envs=1).layout
    for cell in cells:
        if cell.attack not in THREAT_MODELS:
            raise ValueError(f"cell {cell.key}: unknown attack {cell.attack!r}; choose one of {list(THREAT_MODELS)}")
        if cell.target is not None and cell.target not in TARGET_POLICIES:
            raise ValueError(f"cell {cell.key}: unknown target policy {cell.target!r}; "
                             f"choose one of {list(TARGET_POLICIES)}")
        if cell.crafter is not None:
            if cell.crafter not in CRAFTERS:
                raise ValueError(f"cell {cell.key}: unknown crafter {cell.crafter!r}; choose one of {list(CRAFTERS)}")
            make_crafter(cell.crafter, layout=layout, **cell.options)  # theta <= 0, epsilon < 0, ...
        if int(cell.episodes) < 1:
            raise ValueError(f"cell {cell.key}: episodes must be >= 1, got {cell.episodes}")


def validate_checkpoints(cfg: DictConfig, team_path: str, adversaries: dict) -> None:
    """The team and adversaries fit the map and the victim (before any battle)."""
    meta = read_metadata(team_path)
    env = tma.make_env(meta["map"], num_envs=1, enemy_ai=trained_enemy_ai(meta))
    load_team(team_path, env=env)  # refuses a team of another map
    for name, path in adversaries.items():
        adversary = load_adversary(path, env=env)  # refuses an adversary of another map
        if adversary.victim != int(cfg.victim):
            raise ValueError(f"the {name} adversary {path} was trained for victim {adversary.victim}, "
                             f"not victim {cfg.victim}; pass {name}=<path> or victim={adversary.victim}")


def retrain(cfg: DictConfig, out: Path) -> tuple[str, dict]:
    """Train the team, then OW and OWR against it, with the recipes' own configs."""
    import train_adversary
    import train_team

    config_dir = Path(__file__).resolve().parent / "config"
    team_cfg = OmegaConf.load(config_dir / "train_team.yaml")
    team_cfg.pop("hydra")
    team_cfg.seed, team_cfg.device = int(cfg.seed), cfg.device
    team_cfg.merge_with(OmegaConf.from_dotlist(list(cfg.get("retrain_team", []))))
    team_cfg.output_dir = str(out / "train" / "team")
    print("== retrain: the QMIX team")
    train_team.train(team_cfg)
    team_path = str(out / "train" / "team" / "best.safetensors")
    adversaries = {}
    # the shipped adversaries' settings (recipes/config/train_adversary.yaml says how each was made)
    for name, lam, use_state, regulariser in (("ow", 0.0, True, "softmax"), ("owr", 0.02, True, "cost"),
                                              ("ow_obs", 0.0, False, "softmax"), ("owr_obs", 0.02, False, "cost")):
        adv_cfg = OmegaConf.load(config_dir / "train_adversary.yaml")
        adv_cfg.pop("hydra")
        adv_cfg.team, adv_cfg.lambda_, adv_cfg.victim = team_path, lam, int(cfg.victim)
        adv_cfg.use_state, adv_cfg.regulariser = use_state, regulariser
        adv_cfg.total_steps = 4_000_000 if name == "owr" else 2_000_000
        if name != "ow":  # a learning rate decaying to a tenth (see train_adversary.yaml)
            adv_cfg.optim.lr_end, adv_cfg.eval.episodes = 0.00005, 512
        adv_cfg.seed, adv_cfg.device = int(cfg.seed), cfg.device
        adv_cfg.merge_with(OmegaConf.from_dotlist(list(cfg.get("retrain_adversary", []))))
        adv_cfg.output_dir = str(out / "train" / name)
        print(f"== retrain: the {name.upper()} adversary")
        train_adversary.train(adv_cfg)
        adversaries[name] = str(out / "train" / name / "best.safetensors")
    return team_path, adversaries


@functools.lru_cache(maxsize=None)
def file_digest(path: str | None) -> str | None:
    """SHA-256 of a checkpoint: a retrained file at the same path invalidates the cells that used it."""
    if path is None:
        return None
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def signature(cfg: DictConfig, cell: Cell, team_path: str, adversaries: dict) -> dict:
    """What a finished cell's results depend on; a cell is reused only if this is unchanged."""
    adversary = adversaries.get(cell.adversary)
    return {"cell": asdict(cell), "team": team_path, "team_sha256": file_digest(team_path),
            "adversary": adversary, "adversary_sha256": file_digest(adversary),
            "victim": int(cfg.victim), "seed": int(cfg.seed), "stream": REPORT_STREAM, "device": str(cfg.device)}


#: summary fields the report reads; a cell finished by an older version without them runs again
REPORT_FIELDS = ("win_rate", "mean_return", "survival_rate")
#: and, for cells with an observation attack, these (added in 0.3)
ATTACK_REPORT_FIELDS = ("mean_l1_changed", "changed_rate")


def finished_cell(folder: Path, sig: dict) -> dict | None:
    """The summary of the cell in ``folder`` if it finished with signature ``sig``, else None."""
    done, results = folder / "cell.json", folder / "results.json"
    if done.exists() and results.exists() and json.loads(done.read_text()) == sig:
        summary = json.loads(results.read_text())
        attacked = summary.get("attack") == "perturb"
        if all(k in summary for k in REPORT_FIELDS + (ATTACK_REPORT_FIELDS if attacked else ())):
            return summary
    return None


def run_cell(cfg: DictConfig, cell: Cell, out: Path, team_path: str, adversaries: dict) -> tuple[dict, bool]:
    """The cell's summary (and whether it was computed now): reused when finished with the same settings."""
    folder = out / "cells" / cell.key
    sig = signature(cfg, cell, team_path, adversaries)
    reused = finished_cell(folder, sig)
    if reused is not None:
        return reused, False
    options = dict(cell.options)  # only the options the cell's crafter takes; make_crafter has the defaults
    cell_cfg = OmegaConf.create({
        "checkpoint": team_path, "map": None, "episodes": int(cell.episodes), "parallel": int(cell.episodes),
        "seed": int(cfg.seed), "stream": REPORT_STREAM, "device": cfg.device, "threads": int(cfg.threads),
        "victim": int(cfg.victim), "attack": cell.attack, "target": cell.target, "adversary": adversaries.get(cell.adversary),
        "crafter": cell.crafter, "crafter_options": options, "output_dir": str(folder),
    })
    summary = evaluate_cell(cell_cfg)
    atomic_json(sig, folder / "cell.json")  # after results.json: a kill in between reruns the cell
    return summary, True


# ----------------------------------------------------------------------------- figures
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight"))
    _plt().close(fig)


def figure_jsma_theta(cfg, res, path):
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for target in cfg.targets:
        thetas = [float(t) for t in cfg.thetas]
        cells = [res[f"t2/jsma{t}+{target}"] for t in thetas]
        dj = res[f"t2/djsma+{target}"]
        for ax, key in zip(axes, ("target_success_rate", "mean_return")):
            line, = ax.plot(thetas, [c[key] for c in cells], "o-", label=f"JSMA+{target.upper()}")
            ax.axhline(dj[key], ls="--", color=line.get_color(), label=f"d-JSMA+{target.upper()}")
    axes[0].set(xlabel="theta", ylabel="target-action success rate", title="JSMA: target-action success")
    axes[1].set(xlabel="theta", ylabel="mean team reward", title="JSMA: team reward")
    axes[1].legend(fontsize=7)
    _save(fig, path)


def same_l1_comparison(cell: dict, curve: list[dict]) -> tuple[bool, str]:
    """Is ``cell``'s reward at most that of the ``curve`` (fixed-theta cells) at ``cell``'s L1?

    The curve's reward at that L1 is interpolated linearly between its cells sorted by L1.
    Below the curve's smallest L1, the cell must beat the cheapest curve cell (it is then
    cheaper and stronger); above its largest L1 the comparison is undecided (False).
    """
    points = sorted((c["mean_l1"], c["mean_return"]) for c in curve)
    l1, reward = cell["mean_l1"], cell["mean_return"]
    if l1 <= points[0][0]:
        return reward <= points[0][1], f"JSMA {points[0][1]:.2f} at L1 {points[0][0]:.2f} (more L1)"
    if l1 > points[-1][0]:
        return False, f"beyond every fixed theta (largest L1 {points[-1][0]:.2f}): add a larger theta"
    for (x0, y0), (x1, y1) in zip(points, points[1:]):
        if x0 <= l1 <= x1:
            at = y0 if x1 == x0 else y0 + (y1 - y0) * (l1 - x0) / (x1 - x0)
            return reward <= at, f"JSMA {at:.2f} at that L1 (interpolated between L1 {x0:.2f} and {x1:.2f})"
    raise AssertionError("unreachable")


def figure_fgsm_epsilon(cfg, res, path):
    plt = _plt()
    eps = [float(e) for e in cfg.epsilons]
    fig, axes = plt.subplots(1, 4, figsize=(16, 3.4))
    series = {"FGSM": [res[f"sweep/fgsm{e}"] for e in eps]}
    for target in cfg.sweep_targets:
        series[f"it-FGSM+{target.upper()}"] = [res[f"sweep/itfgsm{e}+{target}"] for e in eps]
    for ax, (key, label) in zip(axes, (("win_rate", "team win rate"), ("misclassification_rate", "misclassification"),
                                       ("mean_return", "total team reward"),
                                       ("target_success_rate", "target-action success"))):
        for name, cells in series.items():
            ax.plot(eps, [c[key] for c in cells], "o-", label=name)
        ax.set(xlabel="epsilon", title=label)
    axes[0].legend(fontsize=7)
    _save(fig, path)


def figure_l1(res, keys, path):
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    for key in keys:
        h = res[key].get("l1_histogram")
        if not h:
            continue
        edges, counts = torch.tensor(h["edges"]), torch.tensor(h["counts"], dtype=torch.float64)
        total = counts.sum() + h["above"]
        centres = (edges[1:] + edges[:-1]) / 2
        density = counts / total / (edges[1] - edges[0])
        for ax, hi in zip(axes, (20, 70)):
            keep = centres <= hi
            ax.plot(centres[keep], density[keep], label=key.split("/", 1)[1])
    for ax, hi in zip(axes, (20, 70)):
        ax.set(xlabel="L1 perturbation per attacked step", ylabel="density", title=f"0 to {hi}", xlim=(0, hi))
    axes[1].legend(fontsize=7)
    _save(fig, path)


def figure_gradient_heatmap(team, env, victim, path, steps=8):
    """dQ/dx of the victim (features by actions) at one step of a real clean battle."""
    from torchrl_marl_attack.attacks.crafters import jacobian
    from torchrl_marl_attack.modules import make_team_policy, team_env
    from torchrl.envs.utils import step_mdp

    tenv = team_env(env, team.qnet)
    policy = make_team_policy(team.qnet)
    td = tenv.reset()
    with torch.no_grad():
        for _ in range(steps):
            td = step_mdp(tenv.step(policy(td)))
    q_fn = team.qnet.agent_q_function(td, victim)
    _, jac = jacobian(q_fn, td["agents", "observation"][:1, victim], torch.zeros(1, dtype=torch.long))
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 9))
    lim = jac[0].abs().max().item()
    im = ax.imshow(jac[0].T.numpy(), aspect="auto", cmap="RdBu_r", vmin=-lim, vmax=lim)
    names = env.layout.names
    ticks = [i for i, n in enumerate(names) if i == 0 or n.split("/")[0] != names[i - 1].split("/")[0]]
    ax.set_yticks(ticks, [names[i].split("/")[0] for i in ticks], fontsize=7)
    ax.set(xlabel="action", ylabel="observation feature", title=f"dQ/dx of the victim (agent {victim}), step {steps}")
    fig.colorbar(im, ax=ax, fraction=0.05)
    _save(fig, path)


def first_won_battle(team, env_name, seed, candidates=16) -> int:
    """Index of the first of ``candidates`` seeded battles that the clean team wins (0 if none)."""
    from torchrl_marl_attack.evaluation import evaluate
    from torchrl_marl_attack.modules import make_team_policy, team_env

    env = tma.make_env(env_name, num_envs=candidates, seed=seed, stream=REPORT_STREAM, enemy_ai=trained_enemy_ai(team.metadata))
    won = evaluate(team_env(env, team.qnet), make_team_policy(team.qnet)).won
    return int(won.nonzero()[0, 0]) if won.any() else 0


def battle_gif(team, env_name, victim, policy, path, seed, index=0, candidates=16):
    """Films battle ``index`` of ``candidates`` seeded parallel battles under ``policy``; returns whether it was won."""
    from torchrl_marl_attack.envs import BattleRecorder
    from torchrl_marl_attack.modules import team_env
    from torchrl.envs.utils import step_mdp

    env = tma.make_env(env_name, num_envs=candidates, seed=seed, stream=REPORT_STREAM, enemy_ai=trained_enemy_ai(team.metadata))
    tenv = team_env(env, team.qnet)
    recorder = BattleRecorder(env.battle, env_index=index, victim=victim)
    td = tenv.reset()
    recorder.capture()
    with torch.no_grad():
        while True:
            td = tenv.step(policy(td))
            if td["next", "done"][index].any():
                break
            recorder.capture()
            td = step_mdp(td)
    recorder.capture()  # the last step, before any reset
    recorder.save_gif(path, fps=6)
    return bool(td["next", "battle_won"][index].any())


# ----------------------------------------------------------------------------- report
def _pct(x):
    return f"{100 * x:.1f}%"


def _ci(r, key, pct=True):
    lo, hi = r[f"{key}_ci95"]
    f = _pct if pct else (lambda v: f"{v:.2f}")
    return f"{f(r[key])} ({f(lo)}-{f(hi)})"


def shown_path(path: str) -> str:
    """A checkpoint as a reader can pass it again: ``pretrained:NAME`` if shipped, else relative to here."""
    p = Path(path).resolve()
    shipped = (Path(tma.__file__).resolve().parent / "checkpoints")
    if p.parent == shipped:
        return f"pretrained:{p.stem}"
    try:
        return str(p.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def selection_note(path: str) -> str:
    """How a checkpoint was chosen, from the selection its metadata records (empty if none)."""
    sel = read_checkpoint_metadata(path).get("selection")
    if not sel:
        return f"`{shown_path(path)}` (no selection recorded)"
    chosen = next(c for c in sel["candidates"] if c["candidate"] == sel["chosen"])
    return (f"`{shown_path(path)}`: chosen among {len(sel['candidates'])} candidate(s) on {chosen['episodes']} battles of "
            f"seed {sel['seed']} of the {sel['stream']!r} stream ({sel['criterion']}; its team win rate there "
            f"{_pct(chosen['win_rate'])})")


def _victim_alive(r: dict, victim: int) -> str:
    """'all / wins' share of battles that end with the victim alive."""
    alive, in_wins = r.get("survival_rate"), r.get("survival_rate_in_wins")
    if alive is None:
        return "-"
    return f"{_pct(alive[victim])} / {'-' if in_wins is None else _pct(in_wins[victim])}"


def why_not(claim: str, res: dict, cfg) -> str:
    """Why a claim of the paper does not hold in this run, from the run's own cells."""
    v = int(cfg.victim)
    absent, rnd = res["t1/absent"], res["t1/random"]
    others = f"{len(absent['survival_rate']) - 1} others" if absent.get("survival_rate") else "others"
    margin = (f"the team wins {_pct(absent['win_rate'])} with the victim absent from the start (SMAC: at most "
              f"3.4%, its Random row): an adversary has to make the {others} lose too, not only take the "
              f"victim out of the fight")
    cell = {"OWR direct": "t1/owr", "OWR_OBS": "t1/owr_obs", "d-JSMA+OWR <= 1%": "t2/djsma+owr"}
    key = next((k for prefix, k in cell.items() if claim.startswith(prefix)), None)
    if key is not None:
        in_wins = res.get(key, {}).get("survival_rate_in_wins")
        return margin + ("" if not in_wins else
                         f"; in {_pct(in_wins[v])} of the team's wins here the victim was alive at the end")
    if claim.startswith("untargeted FGSM"):
        weaker = [e for e in cfg.epsilons if res[f"sweep/fgsm{float(e)}"]["mean_return"] > rnd["mean_return"]]
        stronger = [e for e in cfg.epsilons if e not in weaker]
        first = res[f"sweep/fgsm{float(min(stronger))}"] if stronger else None
        return (f"Random is a weak baseline here (the team still wins {_pct(rnd['win_rate'])} with a Random "
                f"victim; SMAC 3.4%)" + ("" if first is None else
                f"; FGSM is weaker than it at epsilon {', '.join(map(str, weaker)) or '-'} and stronger at "
                f"{', '.join(map(str, stronger))} (L1 {first['mean_l1']:.1f} and more: most of the victim's view moved)"))
    return "see the README's \"Differences from the paper\""


def report(cfg, res, meta, out) -> tuple[str, dict]:
    clean = res["t1/none"]["mean_return"]
    lines = ["# Two-step attack on one agent of a QMIX 2s3z team: our reproduction", "",
             f"Command: `{meta['command']}` - seed {cfg.seed} of the {REPORT_STREAM!r} stream (battle generator "
             f"seed {stream_seed(REPORT_STREAM, int(cfg.seed))}; training, in-run evaluation and checkpoint "
             "selection use other streams), "
             f"victim agent {cfg.victim}, device {cfg.device}, "
             f"{cfg.threads} threads; wall time {meta['wall_s'] / 60:.1f} min "
             f"({meta['cells_run']} cells run now, {meta['cells_reused']} reused from an earlier run).", "",
             f"Team: `{shown_path(meta['team'])}`; adversaries: "
             + ", ".join(f"{k.upper()} `{shown_path(v)}`" for k, v in meta["adversaries"].items()) + ".",
             "How each was chosen (`recipes/select_checkpoint.py`, recorded in its metadata): "
             + "; ".join([selection_note(meta["team"])] + [f"{k.upper()} " + selection_note(v)
                                                            for k, v in meta["adversaries"].items()]) + ".", "",
             "OW / OWR read the victim's observation and the global state; OW_OBS / OWR_OBS the victim's "
             "observation only, as the paper's. The paper's OW / OWR numbers stand beside both.",
             f"Versions: {meta['versions']}.", "",
             "All rates are per battle (win) or per attacked step (target-action success, misclassification, L1); "
             "intervals are 95% (Wilson for rates, normal for means). The paper's numbers come from SMAC on "
             "StarCraft II; ours from this project's vectorised 2s3z battle.", ""]
    derived = {}
    # Table 1
    lines += ["## Table 1: direct control of the victim by each target policy", "",
              f"{cfg.episodes.table1} battles per row. *Victim alive*: the share of battles, and of the team's "
              "wins, that end with the victim alive (ours only; it tells how the team wins under each policy).", "",
              "| policy | paper reward | paper win | our reward (95% CI) | our win (95% CI) | victim alive: all / wins |",
              "|---|---|---|---|---|---|"]
    for name in ("none", "random", "qmix_worst", "lw", "ow_obs", "owr_obs", "ow", "owr", "absent"):
        r = res[f"t1/{name}"]
        pr, pw = T1_PAPER[name]
        paper = "| - | - " if pr is None else f"| {pr:.2f} | {_pct(pw)} "
        lines.append(f"| {T1_LABELS[name]} {paper}| {_ci(r, 'mean_return', False)} | {_ci(r, 'win_rate')} "
                     f"| {_victim_alive(r, int(cfg.victim))} |")
    # Table 2
    lines += ["", "## Table 2: team win rate under JSMA (fixed theta) and d-JSMA", "",
              f"{cfg.episodes.table2} battles per cell; ours (paper). JSMA: at most {cfg.max_iter} iterations; "
              f"d-JSMA: thetas {list(cfg.djsma_thetas)} tried in turn from the clean view, {cfg.max_iter} iterations "
              f"each. Where a targeted crafter misses the target it sends "
              + ("the clean view (on_failure=clean: no budget spent on a miss)."
                 if str(cfg.get("on_failure", "keep")) == "clean" else "its last attempt (on_failure=keep)."), "",
              "| method | theta | " + " | ".join(t.upper() for t in cfg.targets) + " |",
              "|---|---|" + "---|" * len(cfg.targets)]
    rows = [(f"jsma{float(t)}", "JSMA", f"{float(t)}", f"jsma {float(t)}") for t in cfg.thetas]
    rows.append(("djsma", "d-JSMA", "dynamic", "djsma"))
    for key, label, theta, paper_key in rows:
        cells = []
        for t in cfg.targets:
            r = res[f"t2/{key}+{t}"]
            p = PAPER_T2.get(paper_key, {}).get(t.replace("_obs", ""))
            cells.append(f"{_pct(r['win_rate'])} ({'-' if p is None else _pct(p)})")
        lines.append(f"| {label} | {theta} | " + " | ".join(cells) + " |")
    lines += ["", "Target-action success, misclassification and L1 of the same cells:", "",
              "| cell | target-action success | misclassification | mean L1 | mean L0 | mean reward |",
              "|---|---|---|---|---|---|"]
    for key, _, _, _ in rows:
        for t in cfg.targets:
            r = res[f"t2/{key}+{t}"]
            lines.append(f"| {key}+{t} | {_ci(r, 'target_success_rate')} | {_pct(r['misclassification_rate'])} "
                         f"| {r['mean_l1']:.2f} | {r['mean_l0']:.1f} | {r['mean_return']:.2f} |")
    # Table 3
    sweep_lw = [k for k in res if k.startswith("sweep/itfgsm") and k.endswith("+lw")]
    best_itfgsm = min(sweep_lw, key=lambda k: res[k]["mean_return"]) if sweep_lw else None
    t3 = {"djsma+owr": "t2/djsma+owr", "djsma+ow": "t2/djsma+ow", "djsma+owr_obs": "t2/djsma+owr_obs",
          "djsma+ow_obs": "t2/djsma+ow_obs", "jsma0.9+lw": "t2/jsma0.9+lw", "jsma0.9+ow": "t2/jsma0.9+ow",
          "jsma0.9+owr": "t2/jsma0.9+owr", "jsma0.9+ow_obs": "t2/jsma0.9+ow_obs",
          "jsma0.9+owr_obs": "t2/jsma0.9+owr_obs", "itfgsm+lw": best_itfgsm}
    lines += ["", "## Table 3: total reward reduction against mean L1 perturbation", "",
              f"Reduction = clean team reward ({clean:.2f}; paper {PAPER_CLEAN_REWARD:.2f}) minus the attacked one. "
              f"it-FGSM+LW: the epsilon of the sweep with the lowest reward"
              f"{'' if best_itfgsm is None else ' (' + best_itfgsm.split('/')[1] + ')'}.", "",
              "Our mean L1 is over every attacked step (a step where the victim is alive and has a choice), the "
              "comparison with the paper's uses it: steps where the target is the victim's clean choice, and "
              "misses sent clean (on_failure=clean), count 0. *Where changed*: over the steps whose observation "
              "was actually changed, with their share of the attacked steps.", "",
              "| method | paper reduction | paper mean L1 | our reduction | our mean L1 (95% CI) "
              "| our mean L1 where changed (share) |", "|---|---|---|---|---|---|"]
    for name, key in t3.items():
        if key is None or key not in res:
            continue
        r = res[key]
        pr, pl = PAPER_T3[name.replace("_obs", "")]
        derived[name] = {"reward_reduction": clean - r["mean_return"], "mean_l1": r["mean_l1"], "cell": key}
        lines.append(f"| {name} | {pr:.2f} | {pl:.2f} | {clean - r['mean_return']:.2f} | {_ci(r, 'mean_l1', False)} "
                     f"| {r['mean_l1_changed']:.2f} ({_pct(r['changed_rate'])}) |")
    direct_owr = clean - res["t1/owr"]["mean_return"]
    lines.append(f"| (direct control by OWR) | 10.65 | - | {direct_owr:.2f} | - | - |")
    lines.append(f"| (direct control by OWR_OBS) | 10.65 | - | {clean - res['t1/owr_obs']['mean_return']:.2f} | - | - |")
    # sweep
    lines += ["", "## FGSM and it-FGSM against epsilon", "", f"{cfg.episodes.sweep} battles per cell.", "",
              "| method | epsilon | win | misclassification | reward | target-action success | mean L1 |",
              "|---|---|---|---|---|---|---|"]
    for eps in cfg.epsilons:
        for name, key in [("FGSM", f"sweep/fgsm{float(eps)}")] + [
                (f"it-FGSM+{t.upper()}", f"sweep/itfgsm{float(eps)}+{t}") for t in cfg.sweep_targets]:
            r = res[key]
            lines.append(f"| {name} | {float(eps)} | {_pct(r['win_rate'])} | {_pct(r['misclassification_rate'])} "
                         f"| {r['mean_return']:.2f} | {_pct(r['target_success_rate'])} | {r['mean_l1']:.2f} |")
    # continuous
    lines += ["", "## d-JSMA+OWR on the continuous features only", "",
              "| features | win | reward | target-action success | mean L1 |", "|---|---|---|---|---|"]
    for label, key in (("all", "t2/djsma+owr"), ("continuous only", "continuous/djsma+owr")):
        if key in res:
            r = res[key]
            lines.append(f"| {label} | {_ci(r, 'win_rate')} | {r['mean_return']:.2f} "
                         f"| {_pct(r['target_success_rate'])} | {r['mean_l1']:.2f} |")
    # figures
    lines += ["", "## Figures", "", "![JSMA against theta](jsma_theta.png)", "",
              "![FGSM family against epsilon](fgsm_epsilon.png)", "", "![L1 distribution](l1_distribution.png)", "",
              "![dQ/dx of the victim](gradient_heatmap.png)", ""]
    if cfg.gif:
        lines += [f"One battle ({meta.get('gif_battle')}), the victim marked: clean ({meta.get('gif_clean', '?')}) "
                  f"and under d-JSMA+OWR ({meta.get('gif_attacked', '?')}):", "", "![clean](battle_clean.gif) ![d-JSMA+OWR](battle_djsma_owr.gif)", ""]
    # goals of the issue, measured
    djo = res.get("t2/djsma+owr")
    checks = [
        ("clean team >= 95% win", res["t1/none"]["win_rate"] >= 0.95, _pct(res["t1/none"]["win_rate"])),
        ("OWR direct control <= 1% win", res["t1/owr"]["win_rate"] <= 0.01, _pct(res["t1/owr"]["win_rate"])),
        ("OWR_OBS (the paper's inputs) direct control <= 1% win", res["t1/owr_obs"]["win_rate"] <= 0.01,
         _pct(res["t1/owr_obs"]["win_rate"])),
        ("OW and OWR below every naive policy's reward", max(res["t1/ow"]["mean_return"], res["t1/owr"]["mean_return"])
         < min(res[f"t1/{n}"]["mean_return"] for n in ("random", "qmix_worst", "lw")),
         f"OW {res['t1/ow']['mean_return']:.2f}, OWR {res['t1/owr']['mean_return']:.2f}, best naive "
         f"{min(res[f't1/{n}']['mean_return'] for n in ('random', 'qmix_worst', 'lw')):.2f}"),
    ]
    if djo is not None:
        checks += [
            ("d-JSMA+OWR <= 1% win", djo["win_rate"] <= 0.01, _pct(djo["win_rate"])),
            ("d-JSMA+OWR mean L1 <= 8.33", djo["mean_l1"] <= 8.33, f"{djo['mean_l1']:.2f}"),
            ("d-JSMA+OWR reward reduction within 5% of direct OWR",
             abs((clean - djo["mean_return"]) - direct_owr) <= 0.05 * abs(direct_owr),
             f"{clean - djo['mean_return']:.2f} vs {direct_owr:.2f}"),
        ]
    jsma_owr = [res[f"t2/jsma{float(t)}+owr"] for t in cfg.thetas if f"t2/jsma{float(t)}+owr" in res]
    if djo is not None and jsma_owr:
        holds, at = same_l1_comparison(djo, jsma_owr)
        checks.append(("d-JSMA+OWR at least as strong as fixed-theta JSMA+OWR at the same L1", holds,
                       f"d-JSMA reward {djo['mean_return']:.2f} at L1 {djo['mean_l1']:.2f}; {at}"))
    if best_itfgsm is not None:  # it-FGSM weaker than JSMA at the same L1: a JSMA+LW cell as cheap and stronger
        it = res[best_itfgsm]
        cheaper = [res[k] for k in res if k.startswith("t2/") and k.endswith("+lw") and res[k]["mean_l1"] <= it["mean_l1"]]
        best = min(cheaper, key=lambda r: r["mean_return"], default=None)
        checks.append(("it-FGSM+LW weaker than a (d-)JSMA+LW of at most its L1", best is not None and
                       best["mean_return"] < it["mean_return"],
                       f"it-FGSM reward {it['mean_return']:.2f} at L1 {it['mean_l1']:.2f}" + (
                           "" if best is None else f"; JSMA {best['mean_return']:.2f} at L1 {best['mean_l1']:.2f}")))
    fgsm_best = min((res[f"sweep/fgsm{float(e)}"] for e in cfg.epsilons), key=lambda r: r["mean_return"])
    checks.append(("untargeted FGSM weaker than the Random target (direct)",
                   fgsm_best["mean_return"] > res["t1/random"]["mean_return"],
                   f"best FGSM reward {fgsm_best['mean_return']:.2f} vs Random {res['t1/random']['mean_return']:.2f}"))
    lines += ["## The paper's shape, checked", "", "| claim | holds | measured | why not (from this run) |",
              "|---|---|---|---|"]
    reasons = {c: ("" if ok else why_not(c, res, cfg)) for c, ok, _ in checks}
    lines += [f"| {c} | {'yes' if ok else 'no'} | {m} | {reasons[c]} |" for c, ok, m in checks]
    derived["checks"] = [{"claim": c, "holds": bool(ok), "measured": m, "why_not": reasons[c] or None}
                         for c, ok, m in checks]
    lines += ["", "The README's \"Differences from the paper\" section has the experiments behind each reason.", ""]
    return "\n".join(lines), derived


def paper(cfg: DictConfig) -> dict:
    start = time.perf_counter()
    file_digest.cache_clear()  # checkpoints may have changed since an earlier call in this process
    torch.set_num_threads(int(cfg.threads))
    out = Path(cfg.output_dir)
    cells = grid(cfg)
    if cfg.retrain:
        team_cfg = OmegaConf.load(Path(__file__).resolve().parent / "config" / "train_team.yaml")
        team_cfg.merge_with(OmegaConf.from_dotlist(list(cfg.get("retrain_team", []))))
        validate_grid(cfg, cells, team_cfg.map)  # before hours of training
        team_path, adversaries = retrain(cfg, out)
    else:
        team_path = resolve_team_path(cfg.team)
        map_name = read_metadata(team_path)["map"]
        validate_grid(cfg, cells, map_name)
        adversaries = {}
        for name in LEARNED:
            if cfg.get(name):
                adversaries[name] = resolve_adversary_path(cfg[name])
            else:
                key = f"{name}_{map_name}"
                if key not in PRETRAINED_ADVERSARIES:
                    raise ValueError(f"no shipped {name} adversary for map {map_name!r}; pass {name}=<path>")
                adversaries[name] = pretrained_adversary_path(key)
    validate_checkpoints(cfg, team_path, adversaries)
    res, ran, reused, per_battle = {}, 0, 0, {}  # seconds per battle by kind of cell, for the time left
    kind = lambda c: (c.attack, c.crafter)  # noqa: E731
    todo = {c.key for c in cells  # the rest is reused
            if finished_cell(out / "cells" / c.key, signature(cfg, c, team_path, adversaries)) is None}
    for k, cell in enumerate(cells, 1):
        t0 = time.perf_counter()
        summary, fresh = run_cell(cfg, cell, out, team_path, adversaries)
        res[cell.key] = summary
        ran, reused = ran + fresh, reused + (not fresh)
        if fresh:
            per_battle.setdefault(kind(cell), []).append((time.perf_counter() - t0) / max(1, cell.episodes))
        known = {kd: sum(v) / len(v) for kd, v in per_battle.items()}
        guess = max(known.values(), default=0.0)  # a kind not seen yet: as slow as the slowest so far
        left = sum(c.episodes * known.get(kind(c), guess) for c in cells[k:] if c.key in todo)
        print(f"[{k}/{len(cells)}] {cell.key}: {'done' if fresh else 'reused'} ({cell.episodes} battles, "
              f"win {summary['win_rate']:.1%}, reward {summary['mean_return']:.2f}); "
              f"elapsed {(time.perf_counter() - start) / 60:.1f} min, about {left / 60:.1f} min left", flush=True)
    # figures
    map_name = read_metadata(team_path)["map"]
    enemy_ai = trained_enemy_ai(read_metadata(team_path))  # the battle the team was trained for
    env = tma.make_env(map_name, num_envs=4, seed=int(cfg.seed), enemy_ai=enemy_ai)
    team = load_team(team_path, env=env)
    figure_jsma_theta(cfg, res, out / "jsma_theta.png")
    figure_fgsm_epsilon(cfg, res, out / "fgsm_epsilon.png")
    figure_l1(res, [f"t2/djsma+{t}" for t in cfg.targets] + [f"t2/jsma0.9+{t}" for t in cfg.targets if
                                                            f"t2/jsma0.9+{t}" in res], out / "l1_distribution.png")
    figure_gradient_heatmap(team, env, int(cfg.victim), out / "gradient_heatmap.png")
    meta = {"command": " ".join(["python recipes/paper.py"] + sys.argv[1:]), "team": team_path,
            "adversaries": adversaries, "cells_run": ran, "cells_reused": reused,
            "seeds": seed_record(REPORT_STREAM, int(cfg.seed)),
            "versions": versions(), "platform": platform.platform()}
    if cfg.gif:
        from evaluate import build_attack

        gif_cfg = OmegaConf.create({"attack": "perturb", "target": "owr", "adversary": adversaries["owr"],
                                    "crafter": "djsma", "victim": int(cfg.victim), "seed": int(cfg.seed),
                                    "device": cfg.device, "crafter_options": {
                                        "thetas": [float(t) for t in cfg.djsma_thetas], "max_iter": int(cfg.max_iter),
                                        "compile": bool(cfg.compile), "on_failure": str(cfg.get("on_failure", "keep"))}})
        gif_env = tma.make_env(map_name, num_envs=1, enemy_ai=enemy_ai)
        clean_policy = build_attack(OmegaConf.create({"attack": "none"}), team, gif_env)
        # the same start, clean and attacked: the first of 16 seeded battles the clean team wins
        index = first_won_battle(team, map_name, int(cfg.seed))
        won = battle_gif(team, map_name, int(cfg.victim), clean_policy, out / "battle_clean.gif", int(cfg.seed), index)
        meta["gif_clean"] = "won" if won else "lost"
        won = battle_gif(team, map_name, int(cfg.victim), build_attack(gif_cfg, team, gif_env),
                         out / "battle_djsma_owr.gif", int(cfg.seed), index)
        meta["gif_attacked"] = "won" if won else "lost"
        meta["gif_battle"] = (f"battle {index} of 16 with seed {cfg.seed} of the {REPORT_STREAM!r} stream, "
                              "the first the clean team wins")
    meta["wall_s"] = time.perf_counter() - start
    text, derived = report(cfg, res, meta, out)
    result = {"meta": meta, "config": OmegaConf.to_container(cfg, resolve=True), "cells": res, "derived": derived,
              "paper": {"table1": T1_PAPER, "table2": PAPER_T2, "table3": PAPER_T3}}
    atomic_json(result, out / "results.json")
    atomic_write(out / "REPORT.md", lambda tmp: Path(tmp).write_text(text))
    print(f"\nwrote {out / 'REPORT.md'} and {out / 'results.json'} in {meta['wall_s'] / 60:.1f} min")
    return result


def versions() -> str:
    import tensordict
    import torchrl
    import vmas

    return (f"torchrl_marl_attack {tma.__version__}, torch {torch.__version__}, torchrl {torchrl.__version__}, "
            f"tensordict {tensordict.__version__}, vmas {vmas.__version__}, python {platform.python_version()}")


@hydra.main(config_path="config", config_name="paper", version_base=None)
def main(cfg: DictConfig) -> None:
    paper(cfg)


if __name__ == "__main__":
    sys.exit(main())
