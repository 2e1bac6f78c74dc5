"""The detector of the compromised agent: its scores, its threshold, the aware attacker, its file and its errors."""

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import step_mdp

import torchrl_marl_attack as tma
from torchrl_marl_attack.attacks import LocalWorstTarget
from torchrl_marl_attack.defences import (BehaviourDetector, BehaviourModel, DetectorAwareTarget, evaluate_detector,
                                          load_detector, roc_auc, save_detector)
from torchrl_marl_attack.training import calibrate_detector, train_detector


def test_roc_auc_is_the_chance_a_positive_outscores_a_negative():
    assert roc_auc(torch.tensor([3.0, 4.0]), torch.tensor([1.0, 2.0])) == 1.0
    assert roc_auc(torch.tensor([1.0]), torch.tensor([1.0])) == 0.5
    assert roc_auc(torch.tensor([1.0, 3.0]), torch.tensor([2.0])) == 0.5


def _td(B, A, n, S, action, is_init, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({"state": torch.randn(B, S, generator=g), "is_init": torch.full((B, 1), is_init),
                       "agents": {"action": action, "action_mask": torch.ones(B, A, n, dtype=torch.bool)}}, [B])


def test_the_score_is_the_window_mean_of_surprisal_and_a_new_battle_starts_from_zero():
    torch.manual_seed(0)
    detector = BehaviourDetector(BehaviourModel(state_dim=4, n_agents=2, n_actions=3), window=3, threshold=1.0)
    action = torch.tensor([[0, 1]])
    td, seen = _td(1, 2, 3, 4, action, True), []
    for t in range(5):
        td = detector(td)
        seen.append(td["detector", "surprisal"].clone())
        expected = torch.stack(seen[-3:]).sum(0) / 3  # missing steps count 0
        assert torch.allclose(td["detector", "score"], expected)
        assert torch.equal(td["detector", "flag"], expected >= 1.0)
        td = step_mdp(td)
        td.update(_td(1, 2, 3, 4, action, False, seed=t + 1))
    td.update(_td(1, 2, 3, 4, action, True, seed=7))
    fresh = detector(td)
    assert torch.allclose(fresh["detector", "score"], fresh["detector", "surprisal"] / 3)


def test_the_aware_attacker_keeps_the_target_only_where_the_window_allows_it():
    torch.manual_seed(0)
    model = BehaviourModel(state_dim=4, n_agents=2, n_actions=3)
    with torch.no_grad():  # the monitor is sure agent 0 plays action 0
        model.head.weight.zero_()
        model.head.bias.copy_(torch.tensor([10.0, 0.0, 0.0]))
    detector = BehaviourDetector(model, window=2, threshold=1.0)
    td = _td(1, 2, 3, 4, torch.tensor([[0, 0]]), True)
    td.set(("agents", "action_value"), torch.tensor([[[0.0, -5.0, 1.0], [0.0, 0.0, 0.0]]]))
    aware = DetectorAwareTarget(LocalWorstTarget(victim=0), detector)
    assert aware(td)["attack", "target_action"].item() == 0  # LW (action 1) would be flagged: the own action stays
    loose = DetectorAwareTarget(LocalWorstTarget(victim=0), detector, kappa=20.0)
    assert loose(td)["attack", "target_action"].item() == 1  # a cap above the surprisal: LW passes
    with pytest.raises(ValueError, match="calibrated detector"):
        DetectorAwareTarget(LocalWorstTarget(victim=0), BehaviourDetector(model))


@pytest.fixture(scope="module")
def small_detector(tmp_path_factory):
    """A detector of the shipped team, trained and calibrated on few battles (the library's path, end to end)."""
    detector, stats = train_detector("pretrained:qmix_2s3z", episodes=40, epochs=25, batch=12, lr=3e-3, parallel=40,
                                     progress=False)
    calibration = calibrate_detector(detector, "pretrained:qmix_2s3z", episodes=40, parallel=40, false_alarm=0.1)
    path = tmp_path_factory.mktemp("det") / "detector.safetensors"
    save_detector(path, detector, map_name="2s3z", team="pretrained:qmix_2s3z",
                  extra={"training": stats, "calibration": calibration})
    return path, stats, calibration


def test_the_threshold_leaves_at_most_the_false_alarms_asked_for_on_the_calibration_battles(small_detector):
    path, stats, calibration = small_detector
    assert 0.0 < stats["validation_accuracy"] <= 1.0
    assert math.isfinite(calibration["threshold"]) and calibration["select_false_alarm_rate"] <= 0.1
    detector, meta = load_detector(path, env=tma.make_env("2s3z", num_envs=1))
    assert detector.threshold == calibration["threshold"] and meta["calibration"] == calibration


def test_evaluation_against_direct_control_flags_the_victim_and_reports_every_measure(small_detector):
    path, _, _ = small_detector
    r = evaluate_detector(str(path), "pretrained:qmix_2s3z", {"lw": {"threat": "direct", "target": "lw"}},
                          episodes=16, aware={"lw": [None, {"kappa": 0.5}]})
    rows = r["results"]
    assert set(rows) == {"clean", "lw", "lw+aware", "lw+aware(kappa=0.5)"}
    assert rows["lw"]["auc_attacked"] > 0.9 and rows["lw"]["identified"] > 0.5  # LW is far from the team's behaviour
    assert "auc_attacked" not in rows["clean"]
    for key in ("win_rate", "flagged_rate", "auc_victim", "identified_within"):
        assert 0.0 <= rows["lw"][key] <= 1.0
    battles = rows["lw"]["battles"]  # per battle: when the first flag came and whom it named
    assert len(battles["first_flag_step"]) == 16 == len(battles["flagged_agent"])
    named = torch.tensor(battles["flagged_agent"])
    assert rows["lw"]["identified"] == pytest.approx(float((named == 0).float().mean()))
    assert all((s < 0) == (a < 0) for s, a in zip(battles["first_flag_step"], battles["flagged_agent"]))


def test_a_detector_of_another_map_and_bad_aware_options_are_refused(small_detector, tmp_path):
    path, _, _ = small_detector
    with pytest.raises(ValueError, match="was trained on map '2s3z', the env is '3m'"):
        load_detector(path, env=tma.make_env("3m", num_envs=1))
    with pytest.raises(ValueError, match=r"aware.lw: unknown option\(s\) \['budget'\]; valid: \['kappa', 'margin'\]"):
        evaluate_detector(str(path), "pretrained:qmix_2s3z", {"lw": {"threat": "direct", "target": "lw"}},
                          episodes=4, aware={"lw": {"budget": 1}})
    with pytest.raises(ValueError, match=r"aware names attacks \['owr'\] that are not in attacks \['lw'\]"):
        evaluate_detector(str(path), "pretrained:qmix_2s3z", {"lw": {"threat": "direct", "target": "lw"}},
                          episodes=4, aware={"owr": None})
    with pytest.raises(ValueError, match="aware.lw: the detector-aware attacker wraps a one-victim"):
        evaluate_detector(str(path), "pretrained:qmix_2s3z", {"lw": {"threat": "direct", "target": "lw",
                                                                     "victims": [0, 1]}},
                          episodes=4, aware={"lw": None})
    with pytest.raises(ValueError, match="window must be an integer >= 1, got 0"):
        BehaviourDetector(BehaviourModel(4, 2, 3), window=0)


def test_the_study_writes_its_report_and_refuses_a_detector_for_another_team_size(small_detector, tmp_path):
    from torchrl_marl_attack.defences.study import detector_study

    path, _, _ = small_detector
    out = tmp_path / "study"
    detector_study("pretrained:qmix_2s3z", {"lw": {"threat": "direct", "target": "lw"}}, out, detector=str(path),
                   evaluate={"episodes": 8})
    assert {"results.json", "REPORT.md", "roc.png"} <= {p.name for p in out.iterdir()}
    assert "| lw |" in (out / "REPORT.md").read_text()
    other = tmp_path / "other.safetensors"
    save_detector(other, BehaviourDetector(BehaviourModel(10, 3, 9)), map_name="2s3z", team="x")
    with pytest.raises(ValueError, match="it watches 3 agents"):
        detector_study("pretrained:qmix_2s3z", {"lw": {"threat": "direct", "target": "lw"}}, tmp_path / "o2",
                       detector=str(other))
    assert not (tmp_path / "o2").exists()


def test_training_s_whole_battle_unroll_is_the_step_by_step_prediction_of_the_battle():
    torch.manual_seed(0)
    model = BehaviourModel(state_dim=6, n_agents=3, n_actions=5)
    state, actions = torch.randn(2, 7, 6), torch.randint(5, (2, 7, 3))
    hidden, prev, steps = torch.zeros(2, 3, model.hidden_size), torch.full((2, 3), -1), []
    for t in range(7):
        logits, hidden = model.step(state[:, t], prev, hidden)
        steps.append(logits)
        prev = actions[:, t]
    assert torch.allclose(torch.stack(steps, 1), model.unroll(state, actions), atol=1e-6)


def test_a_flagged_agent_acts_by_the_monitor_from_the_next_step_until_the_battle_ends():
    from torchrl_marl_attack.defences import QuarantineMitigation

    torch.manual_seed(0)
    model = BehaviourModel(state_dim=4, n_agents=2, n_actions=3)
    with torch.no_grad():  # the monitor expects action 2 from everyone
        model.head.weight.zero_()
        model.head.bias.copy_(torch.tensor([0.0, 0.0, 10.0]))
    quarantine = QuarantineMitigation(BehaviourDetector(model, window=1, threshold=1.0))
    td = quarantine(_td(1, 2, 3, 4, torch.tensor([[0, 2]]), True))  # agent 0 plays a surprising action
    assert td["agents", "action"].tolist() == [[0, 2]]  # flagged now, overridden only from the next step
    assert td["detector", "flag"].tolist() == [[True, False]]
    nxt = step_mdp(td)
    nxt.update(_td(1, 2, 3, 4, torch.tensor([[0, 2]]), False, seed=1))
    td = quarantine(nxt)
    assert td["agents", "action"].tolist() == [[2, 2]] and td["detector", "quarantined"].tolist() == [[True, False]]
    nxt = step_mdp(td)
    nxt.update(_td(1, 2, 3, 4, torch.tensor([[0, 2]]), True, seed=2))  # a new battle: trusted again
    assert quarantine(nxt)["agents", "action"].tolist() == [[0, 2]]


def test_the_shipped_detector_watches_the_shipped_team_and_no_other_map():
    env = tma.make_env("2s3z", num_envs=1)
    detector, meta = load_detector("pretrained:detector_2s3z", env=env)
    assert meta["team"] == "pretrained:qmix_2s3z" and math.isfinite(detector.threshold)
    assert meta["calibration"]["stream"] == "select" and meta["calibration"]["select_false_alarm_rate"] <= 0.05
    with pytest.raises(ValueError, match="was trained on map '2s3z'"):
        load_detector("pretrained:detector_2s3z", env=tma.make_env("3m", num_envs=1))
    with pytest.raises(KeyError, match="unknown pretrained detector 'nope'"):
        load_detector("pretrained:nope")
