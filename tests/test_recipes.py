"""Command-line recipes: the demo, the evaluation recipe (its config through the library's
``experiments.config.run``, which the recipe fronts) and the selection recipe."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

import torchrl_marl_attack as tma
from torchrl_marl_attack.modules import AgentQNetwork, make_mixer
from torchrl_marl_attack.pretrained import CheckpointMismatchError, save_team

ROOT = Path(__file__).resolve().parents[1]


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
    from torchrl_marl_attack.experiments.config import run

    _checkpoint(tmp_path / "team.safetensors")
    summary = run(_eval_cfg(tmp_path, checkpoint=str(tmp_path / "team.safetensors"), episodes=40, parallel=16))
    written = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert written["episodes"] == 40 == summary["episodes"]
    for key in ("win_rate", "win_rate_ci95", "mean_return", "mean_return_ci95"):
        assert key in written
    assert not list((tmp_path / "eval").glob("*.tmp"))


def test_evaluate_recipe_refuses_a_checkpoint_of_another_map(tmp_path):
    from torchrl_marl_attack.experiments.config import run

    _checkpoint(tmp_path / "team.safetensors", "3m")
    with pytest.raises(CheckpointMismatchError, match="trained on map '3m'"):
        run(_eval_cfg(tmp_path, checkpoint=str(tmp_path / "team.safetensors"), map="8m", episodes=4))
    with pytest.raises(FileNotFoundError, match="not found"):
        run(_eval_cfg(tmp_path, checkpoint=str(tmp_path / "nope.safetensors")))
    with pytest.raises(ValueError, match="episodes"):
        run(_eval_cfg(tmp_path, checkpoint=str(tmp_path / "team.safetensors"), episodes=0))


def test_evaluate_recipe_runs_the_observation_attack(tmp_path):
    from torchrl_marl_attack.experiments.config import run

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
    from torchrl_marl_attack.experiments.config import run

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


@pytest.mark.parametrize("spelling, same_as", [("ABSENT", "absent"), (" Absent", "absent"), (None, "none"),
                                               ("null", "none"), ("NONE", "none")])
def test_evaluate_recipe_normalises_the_attack_name_once(tmp_path, spelling, same_as):
    """attack=ABSENT is attack=absent (the victim removed), attack=null the clean team; neither crashes."""
    from torchrl_marl_attack.experiments.config import run

    _checkpoint(tmp_path / "team.safetensors")
    common = dict(checkpoint=str(tmp_path / "team.safetensors"), episodes=8, parallel=8)
    a = run(_eval_cfg(tmp_path / "a", attack=spelling, **common))
    b = run(_eval_cfg(tmp_path / "b", attack=same_as, **common))
    assert a["attack"] == same_as
    for key in ("win_rate", "mean_return", "mean_length", "survival_rate"):
        assert a[key] == b[key]
    if same_as == "absent":  # the victim is dead from the start, so never survives
        assert a["survival_rate"][0] == 0.0


def test_evaluate_recipe_results_equal_a_recomputation_from_the_battles(tmp_path):
    """results.json against the per-battle tensors of an independent library run on the same battles."""
    from torchrl_marl_attack.experiments.config import run

    from torchrl_marl_attack.attacks import LocalWorstTarget, make_crafter, make_observation_attack_policy
    from torchrl_marl_attack.evaluation import evaluate
    from torchrl_marl_attack.modules import make_team_policy, team_env
    from torchrl_marl_attack.pretrained import load_team

    _checkpoint(tmp_path / "team.safetensors")
    run(_eval_cfg(tmp_path, checkpoint=str(tmp_path / "team.safetensors"), episodes=12, parallel=12, seed=3,
                  attack="perturb", target="lw", crafter="jsma", victim=1,
                  **{"crafter_options.compile": False, "crafter_options.theta": 0.9}))
    written = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert written["seeds"]["stream"] == "report" and written["seeds"]["seed"] == 3
    env = tma.make_env("3m", num_envs=12, seed=3, stream="report")
    team = load_team(tmp_path / "team.safetensors", env=env)
    policy = make_observation_attack_policy(make_team_policy(team.qnet), LocalWorstTarget(1, env.n_agents),
                                            make_crafter("jsma", theta=0.9),
                                            lambda td: team.qnet.agent_q_function(td, 1))
    result = evaluate(team_env(env, team.qnet), policy, episodes=12)
    assert written["win_rate"] == pytest.approx(result.won.float().mean().item())
    assert written["mean_return"] == pytest.approx(result.returns.float().mean().item(), abs=1e-5)
    attacked = result.attack
    assert written["attacked_steps"] == attacked["success"].numel() > 0
    assert written["target_success_rate"] == pytest.approx(attacked["success"].float().mean().item())
    assert written["misclassification_rate"] == pytest.approx(attacked["misclassified"].float().mean().item())
    assert written["mean_l1"] == pytest.approx(attacked["l1"].double().mean().item(), rel=1e-5)
    # and the report stream is not the raw seed: the same seed without a stream plays other battles
    raw = evaluate(team_env(tma.make_env("3m", num_envs=12, seed=3), team.qnet), policy, episodes=12)
    assert not torch.equal(raw.lengths, result.lengths) or not torch.equal(raw.returns, result.returns)


@pytest.mark.parametrize("override, message", [
    ({"episodes": 0}, "episodes must be an integer >= 1, got 0"),
    ({"episodes": 2.5}, "episodes must be an integer >= 1, got 2.5"),
    ({"parallel": 0}, "parallel must be an integer >= 1"),
    ({"threads": 0}, "threads must be an integer >= 1"),
    ({"stream": "train"}, None),  # allowed: a user may evaluate on any stream, it is recorded
    ({"stream": "nope"}, "unknown seed stream 'nope'"),
    ({"seed": "abc"}, "seed must be an integer"),
    ({"attack": "absent", "victim": 9}, "victim 9 is outside the team of 3"),
    ({"attack": "direct", "victim": -1, "target": "lw"}, "victim -1 is outside the team"),
    ({"attack": "direct"}, "needs target"),
    ({"attack": "direct", "target": "ow", "adversary": "nope.safetensors"}, "not found"),
    ({"map": "4m"}, "unknown map '4m'"),
    ({"enemy_ai": "smart"}, "enemy_ai must be one of"),
], ids=lambda v: str(v) if not isinstance(v, dict) else ",".join(f"{k}={x}" for k, x in v.items()))
def test_evaluate_recipe_config_battery(tmp_path, override, message):
    from torchrl_marl_attack.experiments.config import run

    _checkpoint(tmp_path / "team.safetensors")
    cfg = _eval_cfg(tmp_path, checkpoint=str(tmp_path / "team.safetensors"), episodes=4, parallel=4)
    for k, v in override.items():
        OmegaConf.update(cfg, k, v, force_add=True)
    if message is None:
        assert run(cfg)["seeds"]["stream"] == override["stream"]
        return
    with pytest.raises((ValueError, FileNotFoundError, KeyError), match=message):
        run(cfg)
    assert not (tmp_path / "eval" / "results.json").exists()


def test_select_checkpoint_recipe_writes_the_choice(tmp_path):
    out = tmp_path / "sel"
    _checkpoint(tmp_path / "a.safetensors")
    _checkpoint(tmp_path / "b.safetensors")
    proc = subprocess.run([sys.executable, str(ROOT / "recipes" / "select_checkpoint.py"), "kind=team",
                           f"candidates=[{tmp_path / 'a.safetensors'},{tmp_path / 'b.safetensors'}]", "episodes=8",
                           "parallel=8", "threads=1", f"output_dir={out}"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    record = json.loads((out / "selection.json").read_text())
    assert record["stream"] == "select" and len(record["candidates"]) == 2 and "chosen:" in proc.stdout
    from torchrl_marl_attack.pretrained import read_metadata
    assert read_metadata(out / "chosen.safetensors")["selection"] == record
    bad = subprocess.run([sys.executable, str(ROOT / "recipes" / "select_checkpoint.py"), "kind=policy",
                          "candidates=[x]", f"output_dir={tmp_path / 'bad'}"], capture_output=True, text=True,
                         timeout=300)
    assert bad.returncode != 0 and "unknown kind 'policy'" in bad.stderr
    assert not (tmp_path / "bad").exists()
