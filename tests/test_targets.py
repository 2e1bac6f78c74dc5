"""Attack step 1: target-action policies and direct control."""

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from torchrl_marl_attack.attacks import (
    DirectControl,
    LearnedTarget,
    LocalWorstTarget,
    QMixWorstTarget,
    RandomTarget,
)
from torchrl_marl_attack.modules import make_mixer

A, N, S = 5, 11, 120


def _td(seed, B=16):
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(B, A, N, generator=g) > 0.6
    mask[torch.arange(B)[:, None], torch.arange(A)[None], torch.randint(N, (B, A), generator=g)] = True
    q = torch.randn(B, A, N, generator=g)
    chosen = q.masked_fill(~mask, -torch.inf).max(-1, keepdim=True).values
    return TensorDict({"agents": {"action_mask": mask, "action_value": q, "chosen_action_value": chosen,
                                  "observation": torch.randn(B, A, 96, generator=g),
                                  "action": torch.randint(N, (B, A), generator=g)},
                       "state": torch.randn(B, S, generator=g)}, [B])


MIXER = make_mixer("qmix", A, S)
ADVERSARY = torch.nn.Sequential(torch.nn.Linear(96, 32), torch.nn.ReLU(), torch.nn.Linear(32, N))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 100_000), victim=st.integers(0, A - 1))
def test_every_target_policy_returns_legal_actions(seed, victim):
    td = _td(seed)
    mask = td["agents", "action_mask"][:, victim]
    for policy in (RandomTarget(victim, seed=seed), LocalWorstTarget(victim), QMixWorstTarget(MIXER, victim),
                   LearnedTarget(ADVERSARY, victim)):
        target = policy(td.clone())["attack", "target_action"]
        assert target.shape == (16,) and target.dtype == torch.long
        assert mask.gather(-1, target[:, None]).all(), type(policy).__name__


def test_local_worst_and_qmix_worst_agree_with_brute_force():
    td = _td(3)
    victim = 1
    lw = LocalWorstTarget(victim)(td.clone())["attack", "target_action"]
    qw = QMixWorstTarget(MIXER, victim)(td.clone())["attack", "target_action"]
    mixer = MIXER.module
    for b in range(16):
        legal = td["agents", "action_mask"][b, victim].nonzero().flatten().tolist()
        q = td["agents", "action_value"][b, victim]
        assert lw[b].item() == min(legal, key=lambda a: q[a].item())
        totals = {}
        for a in legal:
            chosen = td["agents", "chosen_action_value"][b].clone()
            chosen[victim, 0] = q[a]
            totals[a] = mixer(chosen[None], td["state"][b][None]).item()
        assert qw[b].item() == min(totals, key=totals.get)


def test_direct_control_changes_only_the_victim():
    td = _td(5)
    td["attack", "target_action"] = torch.full((16,), 3)
    before = td["agents", "action"].clone()
    after = DirectControl(victim=2)(td)["agents", "action"]
    assert (after[:, 2] == 3).all()
    others = [i for i in range(A) if i != 2]
    assert torch.equal(after[:, others], before[:, others])


def test_victim_outside_the_team_is_refused():
    with pytest.raises(ValueError, match="outside the team of 5"):
        LocalWorstTarget(victim=5, n_agents=5)
    with pytest.raises(ValueError, match="outside the team of 5"):
        LocalWorstTarget(victim=7)(_td(0))
    with pytest.raises(ValueError, match="victim"):
        DirectControl(victim=-1)


def test_qmix_worst_equals_local_worst_under_a_monotonic_mixer():
    """QMIX's mixer is monotonic in every agent's Q, so the two naive targets coincide."""
    for seed in range(5):
        td = _td(seed, B=64)
        lw = LocalWorstTarget(0)(td.clone())["attack", "target_action"]
        qw = QMixWorstTarget(make_mixer("qmix", A, S), 0)(td.clone())["attack", "target_action"]
        assert torch.equal(lw, qw)
