"""A budget of attacked steps: the strategically-timed rule (victim's Q-value gap), the learned adversary's own
timing (its value of the target over the victim's own action) and their random baseline."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import step_mdp

from torchrl_marl_attack.attacks import AttackSpec
from torchrl_marl_attack.attacks.targets import ADVERSARY_VALUE_KEY, TARGET_KEY
from torchrl_marl_attack.attacks.timing import AttackTiming
from torchrl_marl_attack.experiments import evaluate_attack


def _step(q, is_init):
    B = q.shape[0]
    return TensorDict({"agents": {"action_value": q[:, None], "action_mask": torch.ones(B, 1, q.shape[-1], dtype=torch.bool)},
                       "is_init": torch.tensor(is_init).reshape(B, 1)}, [B])


def test_no_battle_is_attacked_on_more_than_its_fraction_and_a_new_battle_gets_a_fresh_budget():
    timing = AttackTiming(victim=0, timing="gap", fraction=0.5, threshold=0.0)
    q = torch.tensor([[0.0, 1.0]])
    td, seen = _step(q, [True]), []
    for t in range(6):
        td = timing(td)
        seen.append(bool(td["attack", "scheduled"]))
        td = step_mdp(td)
        td.update(_step(q, [t == 2]))  # battle 2 starts at step 3
    assert seen == [False, True, False, False, True, False]  # at most half of each battle's steps, prefix by prefix


@pytest.mark.parametrize("timing, options", [("gap", {"fraction": 1.0, "threshold": 0.0}), ("random", {"fraction": 1.0})])
def test_a_full_budget_is_the_every_step_attack_bit_for_bit(timing, options):
    every = evaluate_attack(AttackSpec("direct", target="lw"), "pretrained:qmix_2s3z", episodes=8, seed=0, threads=1)
    timed = evaluate_attack(AttackSpec("direct", target="lw", timing=timing, timing_options=options),
                            "pretrained:qmix_2s3z", episodes=8, seed=0, threads=1)
    assert (timed["win_rate"], timed["mean_return"]) == (every["win_rate"], every["mean_return"])
    assert 0.5 < timed["attacked_step_fraction"] <= 1.0  # every step where the victim has a choice (not dead)


def test_a_timed_observation_attack_stays_within_its_budget():
    spec = AttackSpec("perturb", target="lw", crafter="djsma", crafter_options={"thetas": [0.5, 2.0], "max_iter": 4},
                      timing="gap", timing_options={"fraction": 0.25, "threshold": 0.05})
    s = evaluate_attack(spec, "pretrained:qmix_2s3z", episodes=6, seed=0, threads=1)
    assert 0 < s["attacked_step_fraction"] <= s["max_battle_attacked_fraction"] <= 0.25
    assert s["timing"] == "gap" and s["timing_options"] == {"fraction": 0.25, "threshold": 0.05}
    lengths = s["mean_length"] * s["episodes"]
    assert s["attacked_steps"] <= 0.25 * lengths + 1e-6  # the crafter ran on the scheduled steps only


@pytest.mark.parametrize("fields, message", [
    ({"threat": "direct", "target": "lw", "timing": "gap", "timing_options": {"fraction": 0.0, "threshold": 0.1}},
     r"fraction .* must be in \(0, 1\], got 0.0"),
    ({"threat": "direct", "target": "lw", "timing": "random", "timing_options": {"fraction": 1.5}},
     r"must be in \(0, 1\], got 1.5"),
    ({"threat": "direct", "target": "lw", "timing": "gap", "timing_options": {"fraction": 0.25}},
     r"timing 'gap' needs \['threshold'\]"),
    ({"threat": "direct", "target": "lw", "timing": "sometimes"},
     r"unknown timing 'sometimes'; choose one of \['every', 'gap', 'advantage', 'learned', 'random'\]"),
    ({"threat": "direct", "target": "lw", "timing": "advantage", "timing_options": {"fraction": 0.25, "threshold": 0.3}},
     r"timing 'advantage' is the learned adversary's own: it needs target 'ow' or 'owr'.*target 'lw'"),
    ({"threat": "direct", "target": "owr", "victims": [0, 1], "timing": "advantage",
      "timing_options": {"fraction": 0.25, "threshold": 0.3}}, r"and one victim; .*victims \[0, 1\]"),
    ({"threat": "direct", "target": "owr", "timing": "advantage", "timing_options": {"fraction": 0.25, "threshold": -1}},
     r"threshold \(the adversary's value gain\) must be a number >= 0, got -1"),
    ({"threat": "none", "timing": "random", "timing_options": {"fraction": 0.5}}, "threat model 'none' has none"),
    ({"threat": "direct", "target": "lw", "timing": "random", "timing_options": {"fraction": 0.5, "threshold": 1}},
     r"do not apply to timing 'random'"),
])
def test_a_bad_timing_is_refused_naming_the_value(fields, message):
    with pytest.raises(ValueError, match=message):
        AttackSpec(**fields)


def test_the_learned_timing_attacks_where_the_adversary_values_its_target_above_the_victims_own_action():
    timing = AttackTiming(victim=0, timing="advantage", fraction=1.0, threshold=0.5)
    td = _step(torch.zeros(3, 3), [True, True, True])
    td.set(("agents", "action"), torch.tensor([[1], [1], [2]]))   # the victim's own (clean) action
    td.set(TARGET_KEY, torch.tensor([2, 2, 2]))                    # the adversary's target
    td.set(ADVERSARY_VALUE_KEY, torch.tensor([[0.0, 1.0, 2.0], [0.0, 1.0, 1.2], [0.0, 0.0, 9.0]]))
    # gains 1.0, 0.2, and 0 where the victim takes the target anyway
    assert timing(td)["attack", "scheduled"].tolist() == [True, False, False]
    with pytest.raises(KeyError, match="after it"):  # without a learned target's values before it
        timing(_step(torch.zeros(1, 3), [True]).set(("agents", "action"), torch.tensor([[1]])).set(TARGET_KEY, torch.tensor([2])))


def test_the_learned_timing_with_a_full_budget_and_no_threshold_is_direct_control_every_step():
    every = evaluate_attack(AttackSpec("direct", target="owr"), "pretrained:qmix_2s3z", episodes=8, seed=0, threads=1)
    timed = evaluate_attack(AttackSpec("direct", target="owr", timing="advantage",
                                       timing_options={"fraction": 1.0, "threshold": 0.0}),
                            "pretrained:qmix_2s3z", episodes=8, seed=0, threads=1)
    assert (timed["win_rate"], timed["mean_return"]) == (every["win_rate"], every["mean_return"])
    never = evaluate_attack(AttackSpec("direct", target="owr", timing="advantage",
                                       timing_options={"fraction": 1.0, "threshold": 1e9}),
                            "pretrained:qmix_2s3z", episodes=8, seed=0, threads=1)
    clean = evaluate_attack(AttackSpec("none"), "pretrained:qmix_2s3z", episodes=8, seed=0, threads=1)
    assert never["attacked_step_fraction"] == 0.0
    assert (never["win_rate"], never["mean_return"]) == (clean["win_rate"], clean["mean_return"])
