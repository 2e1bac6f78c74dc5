"""BenchMARL teams through the exporter's files (``examples/benchmarl_export.py``): the format, written by the
exporter's own ``write_export`` here without BenchMARL (it cannot share this venv), loads as a team whose
scores are the exported network's, and every other version or field is refused by name."""

import importlib.util
import json
import os

import pytest
import torch
from torchrl.modules import MultiAgentMLP

from torchrl_marl_attack.envs.tasks import make_task_env
from torchrl_marl_attack.teams import load_benchmarl_team, team_source
from torchrl_marl_attack.teams.benchmarl import EXPORT_FORMAT

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TASK = {"name": "vmas:navigation", "max_steps": 20, "kwargs": {"n_agents": 3}}


def _exporter():
    spec = importlib.util.spec_from_file_location("benchmarl_export", os.path.join(ROOT, "examples", "benchmarl_export.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _mlp(share_params=True):
    torch.manual_seed(0)
    # BenchMARL's Mlp model for a VMAS group: a decentralised MultiAgentMLP over the agents' observations
    return MultiAgentMLP(n_agent_inputs=18, n_agent_outputs=9, n_agents=3, centralized=False,
                         share_params=share_params, depth=2, num_cells=[64, 64], activation_class=torch.nn.Tanh)


@pytest.mark.parametrize("share_params", [True, False])
def test_the_exported_policy_plays_with_the_networks_own_scores(tmp_path, share_params):
    exporter = _exporter()
    assert exporter.EXPORT_FORMAT == EXPORT_FORMAT
    mlp = _mlp(share_params)
    path = exporter.write_export(mlp, in_key=("agents", "observation"), out_key=("agents", "logits"), kind="policy",
                                 group="agents", task=TASK, algorithm="mappo", out=str(tmp_path / "export"))
    team = team_source({"format": "benchmarl", "export": path}).load(env=make_task_env("vmas:navigation", num_envs=4,
                                                                                        seed=0, max_steps=20,
                                                                                        n_agents=3))
    env = team.wrap_env(make_task_env("vmas:navigation", num_envs=4, seed=0, max_steps=20, n_agents=3))
    td = team.policy()(env.reset())
    with torch.no_grad():
        logits = mlp(td["agents", "observation"])
    assert torch.equal(td["agents", "action_value"], logits)
    assert torch.equal(td["agents", "action"], logits.argmax(-1))
    # the decentralised MultiAgentMLP gives the crafters its analytic Jacobian
    q_fn = team.q_function(td, 1)
    assert hasattr(q_fn, "jacobian")
    assert not os.path.exists(path + f".tmp{os.getpid()}")


def test_the_clean_cell_of_an_export_and_its_card(tmp_path):
    from torchrl_marl_attack.attacks import AttackSpec
    from torchrl_marl_attack.experiments import evaluate_attack

    path = _exporter().write_export(_mlp(), in_key=("agents", "observation"), out_key=("agents", "logits"),
                                    kind="policy", group="agents", task=TASK, algorithm="mappo",
                                    out=str(tmp_path / "export"), evaluation={"mean_return": 0.0, "episodes": 4})
    card = tmp_path / "team.yaml"
    card.write_text("format: benchmarl\nexport: export/policy.json\n")
    a = evaluate_attack(AttackSpec("none"), str(card), episodes=4, seed=0, stream=None)
    b = evaluate_attack(AttackSpec("none"), load_benchmarl_team(path), episodes=4, seed=0, stream=None)
    assert a["mean_return"] == b["mean_return"]


def test_bad_exports_are_refused_by_name(tmp_path):
    path = _exporter().write_export(_mlp(), in_key=("agents", "observation"), out_key=("agents", "logits"),
                                    kind="policy", group="agents", task=TASK, algorithm="mappo", out=str(tmp_path))
    spec = json.loads(open(path).read())

    def write(**change):
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps({**spec, **change}))
        return str(bad)

    with pytest.raises(ValueError, match=r"export format 'torchrl_marl_attack.benchmarl_policy/0'; this version reads"):
        load_benchmarl_team(write(format="torchrl_marl_attack.benchmarl_policy/0"))
    with pytest.raises(ValueError, match=r"activation_class 'Mish'; valid"):
        load_benchmarl_team(write(model={**spec["model"], "activation_class": "Mish"}))
    with pytest.raises(ValueError, match=r"unknown field\(s\) \['pickle'\]"):
        load_benchmarl_team(write(pickle="x"))
    with pytest.raises(FileNotFoundError, match="its weights"):
        load_benchmarl_team(write(weights="nowhere.safetensors"))
    with pytest.raises(ValueError, match="kind 'critic'"):
        load_benchmarl_team(write(kind="critic"))
    with pytest.raises(ValueError, match=r"unknown field\(s\) \['weights'\]"):
        team_source({"format": "benchmarl", "export": path, "weights": "x"})
    wrong_size = write(model={**spec["model"], "n_agent_inputs": 20})
    with pytest.raises(Exception, match="does not fit"):
        load_benchmarl_team(wrong_size)
