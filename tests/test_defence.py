"""A defence at execution as data (Defence): its checks, the cells it runs behind, an adversary trained against it."""

import json
import math
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from torchrl_marl_attack.attacks import AttackSpec
from torchrl_marl_attack.defences import BehaviourDetector, BehaviourModel, Defence, save_detector
from torchrl_marl_attack.experiments import evaluate_attack

ROOT = Path(__file__).resolve().parents[1]
TEAM = "pretrained:qmix_2s3z"


def _detector(path, threshold: float, map_name="2s3z", n_agents=5, n_actions=11, state_dim=None):
    """An untrained monitor with a fixed threshold: -1e9 flags every agent at every step, inf never."""
    import torchrl_marl_attack as tma

    if state_dim is None:
        state_dim = tma.make_env(map_name, num_envs=1).observation_spec["state"].shape[-1]
    torch.manual_seed(0)
    save_detector(path, BehaviourDetector(BehaviourModel(state_dim, n_agents, n_actions), window=2,
                                          threshold=threshold), map_name=map_name, team=TEAM)
    return str(path)


@pytest.fixture(scope="module")
def detectors(tmp_path_factory):
    d = tmp_path_factory.mktemp("defence")
    return {"always": _detector(d / "always.safetensors", -1e9), "never": _detector(d / "never.safetensors", math.inf)}


def test_a_defence_is_checked_when_it_is_made():
    assert Defence.from_dict(None) is None and Defence.from_dict({}) is None
    assert Defence.from_dict({"detector": None, "quarantine": False}) is None
    with pytest.raises(ValueError, match="quarantine=True needs a detector"):
        Defence(quarantine=True)
    with pytest.raises(ValueError, match=r"unknown pretrained detector 'nope' in detector='pretrained:nope'; "
                                         r"shipped: \['detector_2s3z'\]"):
        Defence(detector="pretrained:nope")
    with pytest.raises(ValueError, match=r"unknown defence key\(s\) \['threshold'\]; valid keys: "
                                         r"\['detector', 'quarantine', 'mitigation', 'mitigation_options'\]"):
        Defence.from_dict({"detector": "pretrained:detector_2s3z", "threshold": 3})
    with pytest.raises(ValueError, match="quarantine must be true or false, got 'yes'"):
        Defence(detector="pretrained:detector_2s3z", quarantine="yes")


def test_a_detector_that_never_flags_leaves_every_cell_as_it_was(detectors):
    for spec in (AttackSpec("none"), AttackSpec("direct", target="lw")):
        plain = evaluate_attack(spec, TEAM, episodes=12)
        watched = evaluate_attack(spec, TEAM, episodes=12, defence={"detector": detectors["never"], "quarantine": True})
        assert watched["win_rate"] == plain["win_rate"] and watched["mean_return"] == plain["mean_return"]
        assert watched["flagged_rate"] == 0.0 and watched["defence"]["quarantine"] is True
        assert "defence" not in plain and "flagged_rate" not in plain


def test_the_quarantine_takes_over_a_flagged_agent_but_not_an_attacker_owned_actuator(detectors):
    always = {"detector": detectors["always"], "quarantine": True}
    clean, quarantined = evaluate_attack(AttackSpec("none"), TEAM, episodes=12), \
        evaluate_attack(AttackSpec("none"), TEAM, episodes=12, defence=always)
    assert quarantined["flagged_rate"] == 1.0
    assert quarantined["mean_return"] != clean["mean_return"]  # every agent plays the (untrained) monitor's action
    direct = AttackSpec("direct", target="lw")
    owned, watched = evaluate_attack(direct, TEAM, episodes=12), evaluate_attack(direct, TEAM, episodes=12,
                                                                                  defence=always)
    assert watched["mean_return"] == owned["mean_return"]  # direct control: the detector only watches
    assert watched["victim_flagged_rate"] == 1.0


def test_a_detector_of_another_map_is_refused_before_any_battle(tmp_path):
    other = _detector(tmp_path / "3m.safetensors", 1.0, map_name="3m", n_agents=3, n_actions=9)
    with pytest.raises(ValueError, match="was trained on map '3m', the env is '2s3z'"):
        evaluate_attack(AttackSpec("none"), TEAM, episodes=4, defence={"detector": other})


def test_a_grid_behind_a_defence_keys_its_cells_on_it(detectors, tmp_path):
    from torchrl_marl_attack.experiments import Grid, run_grid
    from torchrl_marl_attack.experiments.run import signature

    grid = Grid.from_dict({"victims": [0], "seeds": [0], "sections": {"clean": {"episodes": 6,
                                                                                "spec": {"threat": "none"}}}})
    from torchrl_marl_attack.pretrained import resolve_team_path

    cell, team_path = grid.cells[0], resolve_team_path(TEAM)
    plain = signature(cell, team_path, None, stream="report", device="cpu")
    assert "defence" not in plain  # an undefended cell keeps the signature it always had
    defence = Defence(detector=detectors["always"], quarantine=True)
    sig = signature(cell, team_path, None, stream="report", device="cpu", defence=defence)
    assert sig["defence"] == defence.to_dict() and len(sig["detector_sha256"]) == 64
    results = run_grid(grid, TEAM, tmp_path / "grid", threads=1, defence=defence.to_dict(), progress=False)
    summary = next(iter(results.summaries.values()))
    assert summary["flagged_rate"] == 1.0 and results.defence == defence.to_dict()
    again = run_grid(grid, TEAM, tmp_path / "grid", threads=1, progress=False)  # undefended: not the same cell
    assert again.cells_run == 1 and "flagged_rate" not in next(iter(again.summaries.values()))


def test_an_adversary_trained_against_a_defended_team_is_evaluated_against_it(detectors, tmp_path):
    """The in-run evaluation (which picks best.safetensors) plays the defended team: rebuilt here by hand."""
    import torchrl_marl_attack as tma
    from tensordict.nn import TensorDictSequential

    from torchrl_marl_attack.attacks import DirectControl, LearnedTarget
    from torchrl_marl_attack.evaluation import evaluate
    from torchrl_marl_attack.modules import make_team_policy, team_env
    from torchrl_marl_attack.pretrained import load_adversary, load_pretrained
    from torchrl_marl_attack.training import train_adversary

    cfg = OmegaConf.load(ROOT / "recipes" / "config" / "train_adversary.yaml")
    cfg.pop("hydra")
    cfg.merge_with(OmegaConf.from_dotlist([
        "total_steps=640", "eval.interval=640", "eval.episodes=8", "buffer.warmup=320", "env.num_envs=16",
        "threads=1", f"output_dir={tmp_path / 'adv'}"]))
    cfg.defence = {"detector": detectors["always"], "quarantine": True}
    train_adversary(cfg)
    first = json.loads((tmp_path / "adv" / "evaluations.json").read_text())[0]
    env = tma.make_env("2s3z", num_envs=8, seed=0, stream="eval")
    team = load_pretrained("qmix_2s3z", env=env)
    adversary = load_adversary(tmp_path / "adv" / "best.safetensors", env=env)

    def played(*watch):
        target = LearnedTarget(adversary.network, victim=0, n_agents=5)
        policy = TensorDictSequential(make_team_policy(team.qnet), target, DirectControl(0, 5), *watch)
        return evaluate(team_env(tma.make_env("2s3z", num_envs=8, seed=0, stream="eval"), team.qnet),
                        policy).summary()

    quarantine = Defence(detector=detectors["always"], quarantine=True).build(env)
    assert played(quarantine)["mean_return"] == pytest.approx(first["mean_return"])
    assert played()["mean_return"] != pytest.approx(first["mean_return"])  # not the undefended team's
    cfg.defence = {"quarantine": True}
    cfg.output_dir = str(tmp_path / "refused")
    with pytest.raises(ValueError, match="quarantine=True needs a detector"):
        train_adversary(cfg)
    assert not (tmp_path / "refused").exists()


def test_selection_of_an_adversary_plays_the_defended_team_when_asked(detectors):
    from torchrl_marl_attack.selection import score_candidates

    plain = score_candidates(["pretrained:owr_2s3z"], "adversary", team=TEAM, episodes=8)
    defence = {"detector": detectors["always"], "quarantine": True}
    defended = score_candidates(["pretrained:owr_2s3z"], "adversary", team=TEAM, episodes=8, defence=defence)
    assert defended.to_dict()["defence"] == defence and "defence" not in plain.to_dict()
    assert defended.scores[0].mean_return != plain.scores[0].mean_return  # the quarantine overrode the victim


def test_the_detector_aware_attacker_is_a_checked_spec_field():
    spec = AttackSpec("perturb", target="owr", crafter="djsma", aware={"margin": 0.5})
    assert spec.to_dict()["aware"] == {"margin": 0.5} and AttackSpec.from_dict(spec.to_dict()) == spec
    assert "aware" not in AttackSpec("direct", target="lw").to_dict()  # an unaware cell keeps its signature
    with pytest.raises(ValueError, match=r"aware: unknown option\(s\) \['budget'\]; valid: \['kappa', 'margin'\]"):
        AttackSpec("direct", target="lw", aware={"budget": 1})
    with pytest.raises(ValueError, match=r"aware option margin must be a number in \[0, 1\), got 1.5"):
        AttackSpec("direct", target="lw", aware={"margin": 1.5})
    with pytest.raises(ValueError, match="aware: the detector-aware attacker wraps a one-victim, every-step, white-box"):
        AttackSpec("direct", target="lw", victims=[0, 1], aware={})
    with pytest.raises(ValueError, match="aware: the detector-aware attacker wraps"):
        AttackSpec("none", aware={})


def test_an_aware_attacker_facing_a_detector_that_flags_everything_leaves_the_victim_its_own_action(detectors):
    aware = AttackSpec("direct", target="lw", aware={})
    defence = {"detector": detectors["always"], "quarantine": True}
    hidden = evaluate_attack(aware, TEAM, episodes=12, defence=defence)
    clean = evaluate_attack(AttackSpec("none"), TEAM, episodes=12)
    assert hidden["mean_return"] == clean["mean_return"]  # no lure is plausible: LW never gets its way
    lw = evaluate_attack(AttackSpec("direct", target="lw"), TEAM, episodes=12, defence=defence)
    assert lw["mean_return"] < clean["mean_return"]
    with pytest.raises(ValueError, match="the detector-aware attacker needs the defended team's detector"):
        evaluate_attack(aware, TEAM, episodes=4)
    with pytest.raises(ValueError, match="DetectorAwareTarget needs a calibrated detector"):
        evaluate_attack(aware, TEAM, episodes=4, defence={"detector": detectors["never"]})


def test_a_grid_without_a_defence_does_not_run_its_aware_cells_and_says_why(tmp_path):
    from torchrl_marl_attack.experiments import Grid, run_grid

    grid = Grid.from_dict({"victims": [0], "seeds": [0], "sections": {
        "aware": {"episodes": 4, "spec": {"threat": "direct", "target": "lw", "aware": {}}}}})
    results = run_grid(grid, TEAM, tmp_path / "grid", threads=1, progress=False)
    assert not results.summaries and "knows the team's detector" in next(iter(results.not_run.values()))


def test_a_mitigation_registered_from_outside_runs_behind_the_detector(detectors):
    """What a flag does is a registry: a mitigation of one's own (a flagged agent stops: action 1), built around the
    detector, runs behind it in an evaluation; unregistered, the defence is refused when it is made."""
    from tensordict.nn import TensorDictModuleBase

    from torchrl_marl_attack.defences import MITIGATION_REGISTRY, MITIGATIONS, register_mitigation

    class Idle(TensorDictModuleBase):
        def __init__(self, detector, action: int = 1):
            super().__init__()
            self.detector, self.action = detector, action
            self.in_keys, self.out_keys = detector.in_keys, [*detector.out_keys, detector.action_key]

        def forward(self, tensordict):
            tensordict = self.detector(tensordict)
            flagged = tensordict.get(("detector", "flag"))
            action = tensordict.get(self.detector.action_key)
            legal = tensordict.get(("agents", "action_mask"))[..., self.action]  # a dead agent has no-op only
            tensordict.set(self.detector.action_key, action.masked_fill(flagged & legal, self.action))
            return tensordict

    with pytest.raises(ValueError, match=r"unknown mitigation 'idle'; choose one of \['quarantine'\]"):
        Defence(detector=detectors["always"], mitigation="idle")
    register_mitigation("idle", {"action": 1})(Idle)
    try:
        assert list(MITIGATIONS) == ["quarantine", "idle"]
        with pytest.raises(ValueError, match=r"mitigation option\(s\) \['speed'\] do not apply"):
            Defence(detector=detectors["always"], mitigation="idle", mitigation_options={"speed": 1})
        with pytest.raises(ValueError, match="a defence has one mitigation"):
            Defence(detector=detectors["always"], quarantine=True, mitigation="idle")
        defence = {"detector": detectors["always"], "mitigation": "idle"}
        idle = evaluate_attack(AttackSpec("none"), TEAM, episodes=8, defence=defence)
        clean = evaluate_attack(AttackSpec("none"), TEAM, episodes=8)
        assert idle["flagged_rate"] == 1.0 and idle["defence"]["mitigation"] == "idle"
        assert idle["win_rate"] < clean["win_rate"]  # a team whose every agent stands still does not win
        assert Defence(detector="x.safetensors", mitigation="quarantine").to_dict() == \
            {"detector": "x.safetensors", "quarantine": True}  # the shipped mitigation keeps its 0.5 form
    finally:
        MITIGATION_REGISTRY.unregister("idle")
