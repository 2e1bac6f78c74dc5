"""Several victims at once: each attacked every step toward its own target, the step's entries for the subset."""

import pytest
import torch
from tensordict import TensorDict

import torchrl_marl_attack as tma
from torchrl_marl_attack.attacks import AttackSpec, build_attack_policy
from torchrl_marl_attack.modules import team_env
from torchrl_marl_attack.pretrained import load_pretrained


@pytest.fixture(scope="module")
def battle():
    env = tma.make_env("2s3z", num_envs=6, seed=0, stream="report")
    team = load_pretrained("qmix_2s3z", env=env)
    return env, team


def _first_step(env, team, spec):
    policy = build_attack_policy(spec, team, env)
    td = team_env(env, team.qnet).reset()
    return policy(td)


def test_direct_control_of_two_victims_gives_each_its_own_local_worst_action(battle):
    env, team = battle
    td = _first_step(env, team, AttackSpec("direct", target="lw", victims=[0, 1]))
    q, mask = td["agents", "action_value"], td["agents", "action_mask"]
    worst = q.masked_fill(~mask, torch.inf).argmin(-1)  # LW per agent, on the clean Q-values
    assert torch.equal(td["agents", "action"][:, :2], worst[:, :2])
    greedy = q.masked_fill(~mask, -torch.inf).argmax(-1)
    assert torch.equal(td["agents", "action"][:, 2:], greedy[:, 2:])  # the others act as the team would


def test_an_observation_attack_on_two_victims_perturbs_their_rows_only_and_sums_their_sizes(battle):
    env, team = battle
    spec = AttackSpec("perturb", target="lw", crafter="djsma", crafter_options={"thetas": [0.5, 2.0], "max_iter": 6},
                      victims=[1, 0], victim=1)
    td = team_env(env, team.qnet).reset()
    clean = td["agents", "observation"].clone()
    td = build_attack_policy(spec, team, env)(td)
    delta = (td["agents", "observation"] - clean).abs()
    assert (delta[:, 2:] == 0).all()
    torch.testing.assert_close(td["attack", "l1"], delta[:, :2].sum((-1, -2)))
    assert td["attack", "target_actions"].shape == (6, 2)
    taken = td["agents", "action"][:, [1, 0]]
    hit = (taken == td["attack", "target_actions"]) | ~td["attack", "victims_attacked"]
    assert torch.equal(td["attack", "success"], td["attack", "attacked"] & hit.all(-1))


def test_one_victim_in_the_list_is_the_plain_spec():
    assert AttackSpec("direct", target="lw", victims=[0]) == AttackSpec("direct", target="lw")
    two = AttackSpec("direct", target="lw", victims=[0, 1])
    assert two.to_dict()["victims"] == [0, 1] and AttackSpec.from_dict(two.to_dict()) == two


@pytest.mark.parametrize("fields, message", [
    ({"threat": "direct", "target": "lw", "victims": []}, "victims must be a non-empty list"),
    ({"threat": "direct", "target": "lw", "victims": [0, 0]}, "lists agent 0 twice"),
    ({"threat": "direct", "target": "lw", "victims": [1, 2]}, r"victim 0 \(the cell's key\) is not one of victims \[1, 2\]"),
    ({"threat": "none", "victims": [0, 1]}, "several victims need 'direct' or 'perturb'"),
    ({"threat": "direct", "target": "lw", "victims": [0, -1]}, "victim -1 of victims"),
])
def test_a_bad_victim_subset_is_refused(fields, message):
    with pytest.raises(ValueError, match=message):
        AttackSpec(**fields)


def test_a_victim_outside_the_team_is_refused_before_any_battle(battle):
    env, team = battle
    with pytest.raises(ValueError, match="outside the team of 5 agents"):
        build_attack_policy(AttackSpec("direct", target="lw", victims=[0, 7]), team, env)


def _joint_td(B=6, A=4, n=5, S=7, seed=0):
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(B, A, n, generator=g)
    mask = torch.rand(B, A, n, generator=g) < 0.7
    mask[..., 0] = True
    chosen = q.masked_fill(~mask, -torch.inf).amax(-1, keepdim=True)
    return TensorDict({"agents": {"action_value": q, "chosen_action_value": chosen, "action_mask": mask},
                       "state": torch.randn(B, S, generator=g)}, [B])


def _q_total(mixer, td, victims, actions):
    chosen = td["agents", "chosen_action_value"].clone()
    for i, v in enumerate(victims):
        chosen[:, v, 0] = td["agents", "action_value"][:, v].gather(-1, actions[:, i:i + 1]).squeeze(-1)
    return mixer(chosen.contiguous(), td["state"]).reshape(-1)


def test_the_joint_qmix_worst_is_the_lowest_q_total_over_every_legal_joint_action():
    import itertools

    from torchrl_marl_attack.attacks.several import JointQMixWorst
    from torchrl_marl_attack.modules import make_mixer

    torch.manual_seed(0)
    mixer = make_mixer("qmix", n_agents=4, state_dim=7).module
    td = _joint_td()
    victims = [0, 2]
    found = JointQMixWorst(mixer, victims)(td.clone())["attack", "joint_targets"]
    mask = td["agents", "action_mask"]
    assert mask[torch.arange(6), 0, found[:, 0]].all() and mask[torch.arange(6), 2, found[:, 1]].all()  # legal
    with torch.no_grad():
        for b in range(6):  # brute force, battle by battle
            legal = [(x, y) for x, y in itertools.product(range(5), range(5)) if mask[b, 0, x] and mask[b, 2, y]]
            totals = [_q_total(mixer, td[b:b + 1], victims, torch.tensor([pair]))[0] for pair in legal]
            assert torch.isclose(_q_total(mixer, td[b:b + 1], victims, found[b:b + 1])[0], min(totals))
        greedy = JointQMixWorst(mixer, victims, exact=False)(td.clone())["attack", "joint_targets"]
        independent = torch.stack([td["agents", "action_value"][:, v].masked_fill(~mask[:, v], torch.inf).argmin(-1)
                                   for v in victims], -1)  # not the mixer's: a weaker baseline
        assert (_q_total(mixer, td, victims, found) <= _q_total(mixer, td, victims, greedy) + 1e-6).all()
        assert (_q_total(mixer, td, victims, greedy) <= _q_total(mixer, td, victims, independent) + 1e-6).all()


def test_joint_qmix_worst_plays_through_the_spec_and_is_qmix_worst_for_one_victim():
    from torchrl_marl_attack.experiments import evaluate_attack

    one = evaluate_attack(AttackSpec("direct", target="qmix_worst_joint"), "pretrained:qmix_2s3z", episodes=8,
                          seed=0, threads=1)
    ref = evaluate_attack(AttackSpec("direct", target="qmix_worst"), "pretrained:qmix_2s3z", episodes=8,
                          seed=0, threads=1)
    assert (one["win_rate"], one["mean_return"]) == (ref["win_rate"], ref["mean_return"])
    two = evaluate_attack(AttackSpec("direct", target="qmix_worst_joint", victims=[0, 1]), "pretrained:qmix_2s3z",
                          episodes=8, seed=0, threads=1)
    assert two["mean_return"] < ref["mean_return"]  # two compromised Stalkers hurt more than one
