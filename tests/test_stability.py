"""Victim-level robustness: the hinge on the greedy action's margin under the crafter's own perturbation."""

from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from torchrl_marl_attack.attacks import make_crafter
from torchrl_marl_attack.modules import AgentQNetwork
from torchrl_marl_attack.objectives import ActionStabilityLoss

ROOT = Path(__file__).resolve().parents[1]


def _batch(B=4, T=6, A=2, D=6, n=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({"agents": {"observation": torch.rand(B, T, A, D, generator=g) * 2 - 1,
                                  "action_mask": torch.ones(B, T, A, n, dtype=torch.bool)},
                       ("collector", "mask"): torch.ones(B, T, dtype=torch.bool)}, [B, T])


def test_without_budget_the_hinge_is_the_clean_margin_s():
    torch.manual_seed(0)
    net = AgentQNetwork(obs_dim=6, n_actions=4, n_agents=2, recurrent=False)
    batch = _batch()
    loss = ActionStabilityLoss(net, make_crafter("djsma", max_l1=0.0), margin=0.5, samples=10_000)
    with torch.no_grad():
        q = net.unroll(batch["agents", "observation"]).reshape(-1, 4)
        top2 = q.topk(2, -1).values
        expected = torch.relu(0.5 - (top2[:, 0] - top2[:, 1])).mean()
    assert torch.allclose(loss(batch)["loss_stability"], expected, atol=1e-6)


def test_minimising_it_makes_the_crafter_s_job_harder():
    torch.manual_seed(0)
    net = AgentQNetwork(obs_dim=6, n_actions=4, n_agents=2)
    batch = _batch(B=8, T=8)
    loss = ActionStabilityLoss(net, make_crafter("itfgsm", epsilon=1.0, step_size=0.1), margin=1.0, samples=128,
                               target="runner_up")
    before = loss(batch)
    assert before["stability_flipped"] > 0.2  # a random network is easy to lure
    optimiser = torch.optim.Adam(net.parameters(), lr=1e-2)
    for _ in range(60):
        out = loss(batch)
        optimiser.zero_grad()
        out["loss_stability"].backward()
        optimiser.step()
    after = loss(batch)
    assert after["stability_margin"] > before["stability_margin"] + 0.1
    assert after["stability_flipped"] < before["stability_flipped"]


def test_dead_agents_and_padding_are_never_drawn():
    net = AgentQNetwork(obs_dim=6, n_actions=4, n_agents=2)
    batch = _batch()
    batch["agents", "action_mask"][..., 1:] = False  # everyone dead: no-op only
    out = ActionStabilityLoss(net, make_crafter("itfgsm"), samples=16)(batch)
    assert out["loss_stability"] == 0


@pytest.mark.parametrize("stability, message", [
    ({"weight": 1, "tarrget": "lw"}, r"unknown stability option\(s\) \['tarrget'\]"),
    ({"weight": -1}, "stability.weight must be a number >= 0, got -1"),
    ({"weight": 1, "target": "best"}, r"unknown stability target 'best'; choose one of \['lw', 'runner_up'\]"),
    ({"weight": 1, "crafter": "djsma", "crafter_options": {"epsilon": 0.1}}, "option 'epsilon' does not apply to crafter 'djsma'"),
])
def test_train_team_refuses_bad_stability_settings_before_anything(tmp_path, stability, message):
    from torchrl_marl_attack.experiments import compose_config
    from torchrl_marl_attack.training import train_team

    cfg = compose_config(ROOT / "recipes" / "config", "train_team", [f"output_dir={tmp_path / 'out'}", "threads=1",
                                                                      "env.num_envs=2"])
    OmegaConf.update(cfg, "stability", stability, force_add=True)
    with pytest.raises(ValueError, match=message):
        train_team(cfg)
    assert not (tmp_path / "out").exists()
