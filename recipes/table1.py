"""The paper's Table 1 on our 2s3z: direct control of the victim by each target policy.

    python recipes/table1.py                  # 500 battles per row, shipped team and adversaries
    python recipes/table1.py episodes=1000 ow=path/ow.safetensors owr=path/owr.safetensors

Writes ``table1.md`` (our numbers beside the paper's, 95% confidence intervals) and
``table1.json`` to ``output_dir``, atomically.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

sys.path.insert(0, str(Path(__file__).resolve().parent))
from evaluate import run  # noqa: E402

from torchrl_marl_attack.utils import atomic_json, atomic_write  # noqa: E402

PAPER = {  # the paper's Table 1 (500 games): average reward, team win rate; None: a row of ours only
    "none": (20.00, 0.998), "random": (11.10, 0.034), "qmix_worst": (10.58, 0.0141), "lw": (10.52, 0.010),
    "ow_obs": (9.39, 0.0), "owr_obs": (9.35, 0.0), "ow": (None, None), "owr": (None, None), "absent": (None, None),
}
LABELS = {"none": "none (clean team)", "random": "Random", "qmix_worst": "QMIX Worst", "lw": "Local Worst (LW)",
          "ow_obs": "OW (victim's view, as the paper)", "owr_obs": "OWR (victim's view, as the paper)",
          "ow": "OW, victim's view + state (ours)", "owr": "OWR, victim's view + state (ours)",
          "absent": "victim absent (diagnostic, ours)"}
#: row -> (target policy, shipped adversary); the learned rows differ by what their network reads
LEARNED = {"ow": ("ow", "ow"), "owr": ("owr", "owr"), "ow_obs": ("ow", "ow_obs"), "owr_obs": ("owr", "owr_obs")}


def row_settings(name: str, cfg, map_name: str = "2s3z") -> dict:
    """attack, target and adversary of a Table 1 row (``cfg.<row>`` overrides the shipped adversary)."""
    if name in ("none", "absent"):
        return {"attack": name, "target": None, "adversary": None}
    if name in LEARNED:
        target, shipped = LEARNED[name]
        return {"attack": "direct", "target": target,
                "adversary": cfg.get(name) or f"pretrained:{shipped}_{map_name}"}
    return {"attack": "direct", "target": name, "adversary": None}


def table1(cfg: DictConfig) -> dict:
    rows = {}
    start = time.perf_counter()
    for name in PAPER:
        row_cfg = OmegaConf.create({
            "checkpoint": cfg.checkpoint, "map": None, "episodes": cfg.episodes, "parallel": cfg.parallel,
            "seed": cfg.seed, "device": cfg.device, "threads": cfg.threads, "victim": cfg.victim,
            **row_settings(name, cfg), "output_dir": str(Path(cfg.output_dir) / name),
        })
        print(f"== {LABELS[name]}")
        rows[name] = run(row_cfg)
    lines = ["| policy | paper reward | paper win | our reward (95% CI) | our win (95% CI) |", "|---|---|---|---|---|"]
    for name, r in rows.items():
        pr, pw = PAPER[name]
        lo, hi = r["win_rate_ci95"]
        rlo, rhi = r["mean_return_ci95"]
        paper = "| - | - " if pr is None else f"| {pr:.2f} | {pw:.2%} "
        lines.append(f"| {LABELS[name]} {paper}| {r['mean_return']:.2f} ({rlo:.2f}-{rhi:.2f}) "
                     f"| {r['win_rate']:.1%} ({lo:.1%}-{hi:.1%}) |")
    md = "\n".join(lines)
    out = Path(cfg.output_dir)
    result = {"rows": rows, "paper": PAPER, "episodes": int(cfg.episodes), "victim": int(cfg.victim),
              "seed": int(cfg.seed), "wall_s": time.perf_counter() - start}
    atomic_json(result, out / "table1.json")

    def write_md(tmp):
        with open(tmp, "w") as f:
            f.write(f"# Table 1: direct control of agent {cfg.victim}, {cfg.episodes} battles per row\n\n{md}\n")

    atomic_write(out / "table1.md", write_md)
    print("\n" + md)
    return result


@hydra.main(config_path="config", config_name="table1", version_base=None)
def main(cfg: DictConfig) -> None:
    table1(cfg)


if __name__ == "__main__":
    sys.exit(main())
