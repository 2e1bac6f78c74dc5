"""The learned timing proper: an adversary trained under a step budget chooses the victim's action or "do not attack"."""

import json
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from torchrl_marl_attack.attacks import AttackSpec
from torchrl_marl_attack.attacks.timing import SCHEDULED_KEY, BudgetDecision, BudgetedLearnedTarget
from torchrl_marl_attack.experiments import evaluate_attack
from torchrl_marl_attack.pretrained import load_adversary, load_pretrained_adversary, make_adversary_network

ROOT = Path(__file__).resolve().parents[1]


class _Prefers(torch.nn.Module):
    """A stub adversary: Q = 1 for action ``best`` (``-1``: "do not attack"), 0 elsewhere."""

    def __init__(self, n: int, best: int):
        super().__init__()
        self.n, self.best = n, best

    def forward(self, x):
        q = torch.zeros(*x.shape[:-1], self.n + 1)
        q[..., self.best] = 1.0
        return q


def _play(target, steps, n=3):
    decide = BudgetDecision(victim=0, n_actions=n)
    td = TensorDict({"agents": {"observation": torch.zeros(1, 1, 4), "action_mask": torch.ones(1, 1, n, dtype=torch.bool),
                                "action": torch.zeros(1, 1, dtype=torch.long)},
                     "is_init": torch.ones(1, 1, dtype=torch.bool)}, [1])
    seen = []
    for _ in range(steps):
        td = decide(target(td))
        seen.append(bool(td[SCHEDULED_KEY]))
        nxt = td["next"]
        td = td.exclude("next").update(nxt)
        td["is_init"] = torch.zeros(1, 1, dtype=torch.bool)
    return seen, td


def test_a_budget_trained_adversary_attacks_within_its_budget_and_may_decline():
    eager = BudgetedLearnedTarget(_Prefers(3, 2), victim=0, fraction=0.5, episode_limit=10)
    seen, td = _play(eager, 6)
    assert seen == [False, True, False, True, False, True]  # attack is masked out whenever the budget is spent
    assert td["attack", "target_action"].item() == 2
    assert td["attack", "budget"].shape == (1, 2)
    shy = BudgetedLearnedTarget(_Prefers(3, -1), victim=0, fraction=0.5, episode_limit=10)
    assert _play(shy, 6)[0] == [False] * 6  # "do not attack" chosen: the victim keeps its own action


def test_the_warm_start_keeps_the_every_step_adversarys_values():
    from torchrl_marl_attack.training.adversary import _expand_for_budget

    old = make_adversary_network(96, 11, [32, 32], 120)
    new = make_adversary_network(96, 11, [32, 32], 120, budgeted=True)
    _expand_for_budget(new, old)
    x = torch.randn(5, 216)
    budget = torch.rand(5, 2)
    assert torch.allclose(new(torch.cat([x, budget], -1))[:, :11], old(x), atol=1e-6)


@pytest.fixture(scope="module")
def budgeted(tmp_path_factory):
    """A budget-trained OWR (fraction 0.25), warm-started from the shipped one: a few hundred steps."""
    from torchrl_marl_attack.training import train_adversary

    out = tmp_path_factory.mktemp("budgeted")
    cfg = OmegaConf.load(ROOT / "recipes" / "config" / "train_adversary.yaml")
    cfg.pop("hydra")
    cfg.merge_with(OmegaConf.from_dotlist([
        "total_steps=640", "eval.interval=640", "eval.episodes=8", "buffer.warmup=320", "env.num_envs=16",
        "threads=1", "use_state=true", "network.num_cells=[128,128]", "regulariser=cost", "lambda_=0.02",
        "init_from=pretrained:owr_2s3z", f"output_dir={out}"]))
    cfg.timing = {"fraction": 0.25}
    train_adversary(cfg)
    return out


def test_a_budget_trained_adversary_plays_in_the_library_as_in_its_training_run(budgeted):
    path = budgeted / "best.safetensors"
    assert load_adversary(path).metadata["timing"] == {"fraction": 0.25}
    in_run = json.loads((budgeted / "evaluations.json").read_text())[0]
    spec = AttackSpec("direct", target="owr", adversary=str(path), timing="learned", timing_options={"fraction": 0.25})
    s = evaluate_attack(spec, "pretrained:qmix_2s3z", episodes=8, seed=0, stream="eval", threads=1)
    assert s["mean_return"] == pytest.approx(in_run["mean_return"])  # the same composition as the training run's
    assert 0 < s["attacked_step_fraction"] <= s["max_battle_attacked_fraction"] <= 0.25
    perturb = AttackSpec("perturb", target="owr", adversary=str(path), crafter="djsma", timing="learned",
                         timing_options={"fraction": 0.25}, crafter_options={"thetas": [0.5, 2.0], "max_iter": 4})
    p = evaluate_attack(perturb, "pretrained:qmix_2s3z", episodes=4, seed=0, threads=1)
    assert p["attacked_steps"] <= 0.25 * p["mean_length"] * p["episodes"] + 1e-6


def test_the_learned_timing_refuses_an_adversary_of_another_budget(budgeted):
    path = str(budgeted / "best.safetensors")
    with pytest.raises(ValueError, match=r"fraction 0.5 needs an adversary trained under that budget.*under fraction 0.25"):
        evaluate_attack(AttackSpec("direct", target="owr", adversary=path, timing="learned",
                                   timing_options={"fraction": 0.5}), "pretrained:qmix_2s3z", episodes=2, threads=1)
    with pytest.raises(ValueError, match="trained to act at every step"):
        evaluate_attack(AttackSpec("direct", target="owr", timing="learned", timing_options={"fraction": 0.25}),
                        "pretrained:qmix_2s3z", episodes=2, threads=1)
    with pytest.raises(ValueError, match="timing 'learned' reads the budget-trained"):
        AttackSpec("perturb", target="owr", crafter="djsma", timing="learned", timing_options={"fraction": 0.25},
                   access="transfer", access_options={"surrogate": "pretrained:qmix_2s3z_surrogate"})
    assert load_pretrained_adversary("owr_2s3z").metadata.get("timing") is None


def test_a_grid_refuses_a_learned_timing_cell_with_an_every_step_adversary_before_any_battle(tmp_path):
    from torchrl_marl_attack.experiments import Grid, run_grid

    grid = Grid.from_dict({"victims": [0], "seeds": [0], "adversaries": {"owr": {"policy": "owr", "shipped": "owr"}},
                           "sections": {"clean": {"episodes": 4, "spec": {"threat": "none"}},
                                        "timed": {"episodes": 4, "spec": {"threat": "direct", "target": "owr",
                                                                          "timing": "learned",
                                                                          "timing_options": {"fraction": 0.25}}}}})
    with pytest.raises(ValueError, match=r"cell timed.*trained to act at every step"):
        run_grid(grid, "pretrained:qmix_2s3z", tmp_path / "grid", threads=1, progress=False)
    assert not (tmp_path / "grid").exists()


def test_selection_plays_a_budget_trained_adversary_under_its_budget(budgeted):
    from torchrl_marl_attack.selection import score_candidates

    best = str(budgeted / "best.safetensors")
    selection = score_candidates([best, str(budgeted / "final.safetensors")], kind="adversary", episodes=8)
    score = next(s for s in selection.scores if s.candidate == best)
    spec = AttackSpec("direct", target="owr", adversary=best, timing="learned", timing_options={"fraction": 0.25})
    played = evaluate_attack(spec, "pretrained:qmix_2s3z", episodes=8, seed=0, stream="select", threads=1)
    assert score.mean_return == pytest.approx(played["mean_return"])
