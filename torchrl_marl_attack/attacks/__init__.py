"""The two-step attack: target-action policies (step 1) and, next, adversarial crafters (step 2)."""

from torchrl_marl_attack.attacks.factory import TARGET_POLICIES, make_direct_control_policy, make_target_policy
from torchrl_marl_attack.attacks.targets import (
    TARGET_KEY,
    VICTIM_MASK_KEY,
    DirectControl,
    LearnedTarget,
    LocalWorstTarget,
    QMixWorstTarget,
    RandomTarget,
    TargetPolicy,
)

__all__ = ["TARGET_POLICIES", "make_direct_control_policy", "make_target_policy", "TARGET_KEY", "DirectControl", "LearnedTarget", "LocalWorstTarget", "QMixWorstTarget", "RandomTarget",
           "TargetPolicy", "VICTIM_MASK_KEY"]
