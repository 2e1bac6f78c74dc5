"""The detector of the compromised agent: train, calibrate, evaluate against each attack, report.

    python recipes/detector.py                       # the shipped team, outputs/detector/qmix_2s3z
    python recipes/detector.py evaluate.episodes=100 aware=null mitigate=false   # no aware attacker, no quarantine
    python recipes/detector.py detector=pretrained:detector_2s3z   # evaluate the shipped detector

A Hydra front over :func:`torchrl_marl_attack.defences.study.detector_study`.
"""

from __future__ import annotations

import sys

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from torchrl_marl_attack.defences.study import detector_study


@hydra.main(config_path="config", config_name="detector", version_base=None)
def main(cfg: DictConfig) -> None:
    torch.set_num_threads(int(cfg.threads))
    plain = OmegaConf.to_container(cfg, resolve=True)
    results = detector_study(plain["team"], plain["attacks"], plain["output_dir"], detector=plain["detector"],
                             train=plain["train"], calibrate=plain["calibrate"], evaluate=plain["evaluate"],
                             aware=plain["aware"], mitigate=plain["mitigate"], device=plain["device"])
    for label, r in results["results"].items():
        print(f"{label:>20}: win {r['win_rate']:.1%}, flagged {r['flagged_rate']:.1%}"
              + (f", AUC {r['auc_attacked']:.4f}, victim named within {results['within']} steps "
                 f"{r['identified_within']:.1%}" if "auc_attacked" in r else ""))
    print(f"report: {plain['output_dir']}/REPORT.md")


if __name__ == "__main__":
    sys.exit(main())
