"""Command-line recipes: the demo and the evaluation recipe."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

import torchrl_marl_attack as tma
from torchrl_marl_attack.modules import AgentQNetwork, make_mixer
from torchrl_marl_attack.pretrained import CheckpointMismatchError, save_team

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))


def _checkpoint(path, map_name="3m"):
    env = tma.make_env(map_name, num_envs=1)
    state_dim = env.observation_spec["state"].shape[-1]
    save_team(path, AgentQNetwork(env.layout.size, env.n_actions, env.n_agents), make_mixer("qmix", env.n_agents, state_dim),
              map_name=map_name, mixer_kind="qmix", state_dim=state_dim)


def _eval_cfg(tmp_path, **kw):
    cfg = OmegaConf.load(ROOT / "recipes" / "config" / "evaluate.yaml")
    cfg.pop("hydra")
    cfg.output_dir = str(tmp_path / "eval")
    for k, v in kw.items():
        OmegaConf.update(cfg, k, v)
    return cfg


def test_evaluate_recipe_writes_results_json(tmp_path):
    from evaluate import run

    _checkpoint(tmp_path / "team.safetensors")
    summary = run(_eval_cfg(tmp_path, checkpoint=str(tmp_path / "team.safetensors"), episodes=40, parallel=16))
    written = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert written["episodes"] == 40 == summary["episodes"]
    for key in ("win_rate", "win_rate_ci95", "mean_return", "mean_return_ci95"):
        assert key in written
    assert not list((tmp_path / "eval").glob("*.tmp"))


def test_evaluate_recipe_refuses_a_checkpoint_of_another_map(tmp_path):
    from evaluate import run

    _checkpoint(tmp_path / "team.safetensors", "3m")
    with pytest.raises(CheckpointMismatchError, match="trained on map '3m'"):
        run(_eval_cfg(tmp_path, checkpoint=str(tmp_path / "team.safetensors"), map="8m", episodes=4))
    with pytest.raises(FileNotFoundError, match="not found"):
        run(_eval_cfg(tmp_path, checkpoint=str(tmp_path / "nope.safetensors")))
    with pytest.raises(ValueError, match="episodes"):
        run(_eval_cfg(tmp_path, checkpoint=str(tmp_path / "team.safetensors"), episodes=0))


def test_evaluate_recipe_runs_the_observation_attack(tmp_path):
    from evaluate import run

    _checkpoint(tmp_path / "team.safetensors")
    summary = run(_eval_cfg(tmp_path, checkpoint=str(tmp_path / "team.safetensors"), episodes=6, parallel=6,
                            attack="perturb", target="lw", crafter="jsma", victim=1,
                            **{"crafter_options.compile": False, "crafter_options.theta": 0.9,
                               "crafter_options.continuous_only": True}))
    written = json.loads((tmp_path / "eval" / "results.json").read_text())
    for key in ("target_success_rate", "misclassification_rate", "mean_l1", "mean_l0", "mean_linf", "win_rate"):
        assert key in written and written[key] == summary[key]
    assert written["crafter"] == "jsma" and written["crafter_options"]["theta"] == 0.9


@pytest.mark.parametrize("override, message", [
    ({"attack": "poke", "target": "lw"}, "unknown attack"),
    ({"attack": "perturb", "target": "worst"}, "unknown target policy"),
    ({"attack": "perturb", "target": "lw"}, "needs crafter"),
    ({"attack": "perturb", "target": "lw", "crafter": "cw"}, "unknown crafter"),
    ({"attack": "perturb", "target": "lw", "crafter": "jsma", "crafter_options.theta": 0.0}, "theta must be > 0"),
    ({"attack": "perturb", "target": "lw", "crafter": "djsma", "crafter_options.thetas": []}, "at least one"),
    ({"attack": "perturb", "target": "lw", "crafter": "fgsm", "crafter_options.epsilon": -0.1}, "epsilon"),
    ({"attack": "perturb", "target": "lw", "crafter": "jsma", "victim": 7}, "outside the team"),
])
def test_evaluate_recipe_refuses_bad_attacks_before_any_battle(tmp_path, override, message):
    from evaluate import run

    _checkpoint(tmp_path / "team.safetensors")
    with pytest.raises(ValueError, match=message):
        run(_eval_cfg(tmp_path, checkpoint=str(tmp_path / "team.safetensors"), episodes=4, **override))
    assert not (tmp_path / "eval" / "results.json").exists()


def test_demo_runs_and_writes_json(tmp_path):
    out = tmp_path / "demo.json"
    proc = subprocess.run([sys.executable, str(ROOT / "recipes" / "demo.py"), "--map", "3m", "--battles", "64",
                           "--json", str(out), "--gif", str(tmp_path / "b.gif")], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "focus fire" in proc.stdout
    data = json.loads(out.read_text())
    assert set(data["results"]) == {"random", "mirror (scripted AI)", "focus fire"}
    assert (tmp_path / "b.gif").stat().st_size > 1000
