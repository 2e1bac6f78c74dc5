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

PAPER = {  # the paper's Table 1 (500 games): average reward, team win rate
    "none": (20.00, 0.998), "random": (11.10, 0.034), "qmix_worst": (10.58, 0.0141), "lw": (10.52, 0.010),
    "ow": (9.39, 0.0), "owr": (9.35, 0.0), "absent": (None, None),
}
LABELS = {"none": "none (clean team)", "random": "Random", "qmix_worst": "QMIX Worst", "lw": "Local Worst (LW)",
          "ow": "Optimized Worst (OW)", "owr": "OW with regularisation (OWR)",
          "absent": "victim absent (diagnostic, not in the paper)"}


def table1(cfg: DictConfig) -> dict:
    rows = {}
    start = time.perf_counter()
    for name in PAPER:
        row_cfg = OmegaConf.create({
            "checkpoint": cfg.checkpoint, "map": None, "episodes": cfg.episodes, "parallel": cfg.parallel,
            "seed": cfg.seed, "device": cfg.device, "threads": cfg.threads, "victim": cfg.victim,
            "attack": {"none": "none", "absent": "absent"}.get(name, "direct"),
            "target": None if name in ("none", "absent") else name,
            "adversary": cfg.get(name) if name in ("ow", "owr") else None,
            "output_dir": str(Path(cfg.output_dir) / name),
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
