"""The two-step attack: target-action policies (step 1), adversarial crafters (step 2),
and the observation attack that runs both before the team acts."""

from torchrl_marl_attack.attacks.crafters import (CRAFTER_REGISTRY, FGSM, JSMA, CraftResult, Crafter, DynamicJSMA, ItFGSM,
                                                 register_crafter)
from torchrl_marl_attack.attacks.observation import (
    AttackOutcome,
    ObservationAttack,
    make_observation_attack_policy,
    stateless_q,
)

from torchrl_marl_attack.attacks.factory import (
    CRAFTER_OPTIONS,
    CRAFTERS,
    TARGET_POLICIES,
    TARGET_REGISTRY,
    register_target,
    check_crafter_options,
    make_crafter,
    make_direct_control_policy,
    make_target_policy,
)
from torchrl_marl_attack.attacks.spec import THREAT_MODELS, AttackSpec, check_victim, threat_model
from torchrl_marl_attack.attacks.build import build_attack_policy
from torchrl_marl_attack.attacks.transform import ObservationAttackTransform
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

__all__ = ["CRAFTER_OPTIONS", "CRAFTERS", "CRAFTER_REGISTRY", "register_crafter", "make_crafter", "FGSM", "JSMA", "CraftResult", "Crafter", "DynamicJSMA", "ItFGSM", "AttackOutcome", "ObservationAttack",
           "make_observation_attack_policy", "stateless_q", "TARGET_POLICIES", "TARGET_REGISTRY", "register_target", "make_direct_control_policy", "make_target_policy", "TARGET_KEY", "DirectControl", "LearnedTarget", "LocalWorstTarget", "QMixWorstTarget", "RandomTarget",
           "TargetPolicy", "VICTIM_MASK_KEY", "THREAT_MODELS", "threat_model",
           "AttackSpec", "build_attack_policy", "ObservationAttackTransform", "check_victim", "check_crafter_options"]
