"""A joint adversary: one network, a head per victim, trained to control a subset of the team together."""

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.objectives import ValueEstimators

import torchrl_marl_attack as tma
from torchrl_marl_attack.attacks import AttackSpec, build_attack_policy
from torchrl_marl_attack.attacks.several import JointLearnedTarget
from torchrl_marl_attack.experiments import Grid, compose_config, run_grid
from torchrl_marl_attack.modules import team_env
from torchrl_marl_attack.objectives import OWRLoss
from torchrl_marl_attack.pretrained import (load_adversary, load_team, make_adversary_network, resolve_team_path,
                                            save_adversary)

from tiny_checkpoints import tiny_checkpoints

ROOT = Path(__file__).resolve().parents[1]


def _batch(B=7, k=2, n=5, obs=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(B, k, n, generator=g) > 0.3
    mask[..., 0] = True
    next_mask = torch.rand(B, k, n, generator=g) > 0.3
    next_mask[..., 1] = True
    action = torch.stack([torch.multinomial(m.float(), 1).squeeze(-1) for m in mask.reshape(-1, n)]).reshape(B, k)
    return TensorDict({
        "observation": torch.randn(B, obs, generator=g), "action": action, "action_mask": mask,
        "victim_action_value": torch.randn(B, k, n, generator=g),
        "next": {"observation": torch.randn(B, obs, generator=g), "action_mask": next_mask,
                 "reward": torch.randn(B, 1, generator=g), "terminated": torch.rand(B, 1, generator=g) > 0.7},
    }, [B])


@pytest.mark.parametrize("regulariser", ["cost", "softmax"])
def test_the_joint_loss_values_a_joint_action_as_the_sum_of_its_heads(regulariser):
    torch.manual_seed(0)
    net = make_adversary_network(3, 5, [16], state_dim=0, heads=2)  # reads 2 * 3 features
    loss = OWRLoss(TensorDictModule(net, ["observation"], ["action_value"]), lambda_=0.3, double_q=False,
                   regulariser=regulariser, joint=True)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    td = _batch()
    out = loss(td)
    # by hand: Q(o, a) = sum_k Q_k(o, a_k); y = r - [lambda sum_k d_k^2] + gamma (1 - done) sum_k max_legal Q_k(o', .)
    q, q_next = net(td["observation"]), net(td["next", "observation"]).detach()
    taken = q.gather(-1, td["action"][..., None]).squeeze(-1).sum(-1)
    nxt = q_next.masked_fill(~td["next", "action_mask"], -torch.inf).amax(-1).sum(-1)
    v, legal = td["victim_action_value"], td["action_mask"]
    best = v.masked_fill(~legal, -torch.inf).amax(-1)
    d_taken = v.gather(-1, td["action"][..., None]).squeeze(-1) - best  # [B, k]
    r = td["next", "reward"].squeeze(-1) - (0.3 * d_taken.pow(2).sum(-1) if regulariser == "cost" else 0)
    y = r + 0.9 * (~td["next", "terminated"].squeeze(-1)).float() * nxt
    torch.testing.assert_close(out["loss_td"], (y - taken).pow(2).mean())
    if regulariser == "softmax":
        pi = torch.softmax(q.masked_fill(~legal, -torch.inf), -1)
        d = (pi * v.masked_fill(~legal, 0)).sum(-1) - best
        torch.testing.assert_close(out["loss_regulariser"], 0.3 * d.pow(2).sum(-1).mean())
    out["loss"].backward()


def test_one_head_of_the_joint_loss_is_the_single_victim_loss():
    torch.manual_seed(1)
    single = make_adversary_network(6, 5, [16])
    joint = make_adversary_network(6, 5, [16], heads=1)  # heads=1 is the single-victim network
    joint.load_state_dict(single.state_dict())
    td = _batch(k=1)
    flat = td.clone()
    for key in ("action", "action_mask", "victim_action_value", ("next", "action_mask")):
        flat.set(key, td.get(key).squeeze(1))

    class OneHead(torch.nn.Module):  # the same weights, the victims' dimension added
        def forward(self, x):
            return single(x).unsqueeze(-2)

    a = OWRLoss(TensorDictModule(OneHead(), ["observation"], ["action_value"]), lambda_=0.1, regulariser="cost",
                joint=True)
    b = OWRLoss(TensorDictModule(joint, ["observation"], ["action_value"]), lambda_=0.1, regulariser="cost")
    for loss in (a, b):
        loss.make_value_estimator(ValueEstimators.TD0, gamma=0.99)
    torch.testing.assert_close(a(td)["loss"], b(flat)["loss"])


def test_the_joint_target_is_every_heads_best_legal_action():
    torch.manual_seed(2)
    net = make_adversary_network(4, 3, [8], state_dim=2, heads=2)
    obs, state = torch.randn(6, 3, 4), torch.randn(6, 2)
    mask = torch.rand(6, 3, 3) > 0.4
    mask[..., 2] = True
    td = TensorDict({("agents", "observation"): obs, ("agents", "action_mask"): mask, "state": state}, [6])
    out = JointLearnedTarget(net, victims=[2, 0], state_key="state")(td)
    q = net(torch.cat([obs[:, 2], obs[:, 0], state], -1))  # the victims' views in the adversary's order, then state
    expected = q.masked_fill(~mask[:, [2, 0]], -torch.inf).argmax(-1)
    assert torch.equal(out["attack", "joint_targets"], expected)
    assert torch.equal(out["attack", "joint_action_mask"], mask[:, [2, 0]])


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A joint OWR of both Stalkers, a few hundred steps of the recipe's loop against the shipped team."""
    from torchrl_marl_attack.training import train_adversary

    out = tmp_path_factory.mktemp("joint")
    train_adversary(compose_config(ROOT / "recipes" / "config", "train_adversary", [
        "total_steps=640", "eval.interval=640", "eval.episodes=8", "buffer.warmup=320", "env.num_envs=16",
        "threads=1", "use_state=true", "network.num_cells=[32]", "regulariser=cost", "lambda_=0.02",
        "victims=[1,0]", "victim=1", f"output_dir={out}"]))
    return out / "final.safetensors"


def test_a_trained_joint_adversary_controls_every_victim_through_the_spec(trained):
    adversary = load_adversary(trained)
    assert adversary.victims == [1, 0] and adversary.metadata["victim"] == 1
    env = tma.make_env("2s3z", num_envs=6, seed=0, stream="report")
    team = load_team(resolve_team_path("pretrained:qmix_2s3z"), env=env)
    spec = AttackSpec("direct", target="owr", victims=[0, 1], adversary=str(trained))
    td = build_attack_policy(spec, team, env)(team_env(env, team.qnet).reset())
    obs, mask = td["agents", "observation"], td["agents", "action_mask"]
    q = adversary.network(torch.cat([obs[:, 1], obs[:, 0], td["state"]], -1))  # heads: victim 1, victim 0
    want = q.masked_fill(~mask[:, [1, 0]], -torch.inf).argmax(-1)
    assert torch.equal(td["agents", "action"][:, [1, 0]], want)
    greedy = td["agents", "action_value"].masked_fill(~mask, -torch.inf).argmax(-1)
    assert torch.equal(td["agents", "action"][:, 2:], greedy[:, 2:])  # the others act as the team would


def test_a_joint_adversary_is_refused_for_another_subset_or_alone(trained):
    env = tma.make_env("2s3z", num_envs=2)
    team = load_team(resolve_team_path("pretrained:qmix_2s3z"), env=env)
    with pytest.raises(ValueError, match=r"is a joint adversary of victims \[1, 0\]; victims \[0, 2\] need"):
        build_attack_policy(AttackSpec("direct", target="owr", victims=[0, 2], adversary=str(trained)), team, env)
    with pytest.raises(ValueError, match=r"is a joint one, for victims \[1, 0\] together"):
        build_attack_policy(AttackSpec("direct", target="owr", victim=1, adversary=str(trained)), team, env)
    with pytest.raises(ValueError, match=r"trained for the one victim \[0\]; victims \[0, 1\] need a joint"):
        build_attack_policy(AttackSpec("direct", target="owr", victims=[0, 1], adversary="pretrained:owr_2s3z"),
                            team, env)


def test_a_grid_cell_of_several_victims_plays_the_joint_checkpoint_given_for_them(tmp_path):
    team, advs = tiny_checkpoints(tmp_path)  # 3m
    env = tma.make_env("3m", num_envs=1)
    joint = tmp_path / "joint.safetensors"
    save_adversary(joint, make_adversary_network(env.layout.size, env.n_actions, [8], heads=2), map_name="3m",
                   victim=0, victims=[0, 1], obs_dim=env.layout.size, n_actions=env.n_actions, num_cells=[8],
                   lambda_=0.0, team=str(team))
    sections = {"k2": {"episodes": 2, "spec": {"threat": "direct", "target": "joint", "victims": [0, 1]}},
                "k1": {"episodes": 2, "spec": {"threat": "direct", "target": "one"}}}
    grid = Grid.from_dict({"adversaries": {"joint": {"policy": "owr", "checkpoint": [str(advs["owr"]), str(joint)]},
                                           "one": {"policy": "owr", "checkpoint": [str(joint), str(advs["owr"])]}},
                           "sections": sections})
    results = run_grid(grid, str(team), tmp_path / "out", threads=1, progress=False)
    assert results.adversaries[("joint", "0+1")] == str(joint)  # the subset's joint checkpoint, not victim 0's
    assert results.adversaries[("one", 0)] == str(advs["owr"])  # and a one-victim cell: never the joint one
    assert len(results.summaries) == 2
    bad = Grid.from_dict({"adversaries": {"joint": {"policy": "owr", "checkpoint": str(joint)}},
                          "sections": {"k2": {"episodes": 2, "spec": {"threat": "direct", "target": "joint",
                                                                       "victims": [0, 2]}}}})
    results = run_grid(bad, str(team), tmp_path / "bad", threads=1, progress=False)  # no joint one for [0, 2]
    assert results.summaries == {} and not (tmp_path / "bad" / "cells").exists()  # nor a shipped one: not run
    assert "no joint checkpoint given for them" in next(iter(results.not_run.values()))
    assert "train_adversary.py victims=[0,2]" in next(iter(results.not_run.values()))


def test_selection_plays_a_joint_adversary_on_its_whole_subset_and_refuses_to_mix_it_with_one_victims(trained):
    from torchrl_marl_attack.experiments.cell import evaluate_attack
    from torchrl_marl_attack.selection import SELECT_STREAM, score_candidates

    best = trained.parent / "best.safetensors"
    sel = score_candidates([str(trained), str(best)], kind="adversary", episodes=4, seed=0)
    spec = AttackSpec("direct", target="owr", adversary=str(trained), victim=1, victims=[1, 0])
    direct = evaluate_attack(spec, "pretrained:qmix_2s3z", episodes=4, seed=0, stream=SELECT_STREAM, threads=1)
    score = next(s for s in sel.scores if s.candidate == str(trained))
    assert score.mean_return == pytest.approx(direct["mean_return"])  # the same battles, both victims controlled
    with pytest.raises(ValueError, match=r"candidates attack different victims \[\[0\], \[1, 0\]\]"):
        score_candidates([str(trained), "pretrained:owr_2s3z"], kind="adversary", episodes=2)
