"""Defences of a c-MARL team and what they are measured against (the paper's "Discussion on Defense").

* :mod:`~torchrl_marl_attack.defences.training_attack`: adversarial team training, every agent
  a potential adversary (used by :func:`~torchrl_marl_attack.training.train_team` through its
  ``adversarial`` config and by :func:`~torchrl_marl_attack.training.train_robust_team`);
* :mod:`~torchrl_marl_attack.defences.detector`: a centralised monitor that predicts each
  agent's action from the state and flags the agent whose behaviour departs from it (trained and
  calibrated by :mod:`torchrl_marl_attack.training.detector`), with the detector-aware attacker it
  must also be measured against (:mod:`torchrl_marl_attack.attacks.aware`);
* :mod:`~torchrl_marl_attack.defences.defence`: :class:`Defence`, the detector and its quarantine as
  data, for a grid cell, one evaluation or an adversary trained against the defended team.
"""

from torchrl_marl_attack.defences.defence import (MITIGATION_REGISTRY, MITIGATIONS, Defence, defended_policy,
                                                  flag_summary, register_mitigation)
from torchrl_marl_attack.defences.detector import (
    BehaviourDetector,
    BehaviourModel,
    DetectorAwareTarget,
    QuarantineMitigation,
    evaluate_detector,
    load_detector,
    roc_auc,
    save_detector,
)
from torchrl_marl_attack.defences.training_attack import (
    FORCED_KEY,
    TRAINING_ATTACKS,
    TrainingAttack,
    check_training_attack,
    make_training_attack,
)

__all__ = ["Defence", "defended_policy", "flag_summary", "MITIGATION_REGISTRY", "MITIGATIONS", "register_mitigation", "BehaviourDetector", "BehaviourModel", "DetectorAwareTarget", "QuarantineMitigation", "evaluate_detector",
           "load_detector", "roc_auc", "save_detector", "FORCED_KEY", "TRAINING_ATTACKS", "TrainingAttack", "check_training_attack", "make_training_attack"]
