"""recipes/paper.py on a tiny grid: the report is written, finished cells are reused,
and bad settings fail before any battle."""

import json
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

import torchrl_marl_attack as tma
from torchrl_marl_attack.modules import AgentQNetwork, make_mixer
from torchrl_marl_attack.pretrained import CheckpointMismatchError, make_adversary_network, save_adversary, save_team

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))


def _files(tmp_path, map_name="3m"):
    env = tma.make_env(map_name, num_envs=1)
    state_dim = env.observation_spec["state"].shape[-1]
    team = tmp_path / f"team_{map_name}.safetensors"
    save_team(team, AgentQNetwork(env.layout.size, env.n_actions, env.n_agents), make_mixer("qmix", env.n_agents, state_dim),
              map_name=map_name, mixer_kind="qmix", state_dim=state_dim)
    advs = {}
    for name, lam, state in (("ow", 0.0, state_dim), ("owr", 0.05, state_dim), ("ow_obs", 0.0, 0),
                             ("owr_obs", 0.05, 0)):
        advs[name] = tmp_path / f"{name}_{map_name}.safetensors"
        net = make_adversary_network(env.layout.size, env.n_actions, [16], state_dim=state)
        save_adversary(advs[name], net, map_name=map_name, victim=0, obs_dim=env.layout.size,
                       n_actions=env.n_actions, num_cells=[16], lambda_=lam, team=str(team), state_dim=state)
    return team, advs


def _cfg(tmp_path, team, advs, **kw):
    cfg = OmegaConf.load(ROOT / "recipes" / "config" / "paper.yaml")
    cfg.pop("hydra")
    cfg.merge_with(OmegaConf.from_dotlist([
        f"team={team}", *(f"{k}={v}" for k, v in advs.items()), f"output_dir={tmp_path / 'paper'}",
        "targets=[lw,owr,owr_obs]",
        "episodes.table1=3", "episodes.table2=2", "episodes.sweep=2", "episodes.continuous=2",
        "thetas=[0.5]", "djsma_thetas=[0.3,0.9]", "max_iter=4", "epsilons=[0.3]", "sweep_targets=[lw]",
        "compile=false", "gif=false", "threads=1"]))
    for k, v in kw.items():
        OmegaConf.update(cfg, k, v)
    return cfg


def _row(report: str, section: str, label: str) -> list[str]:
    """The cells of the row that starts with ``label`` in the report's section ``## <section>...``."""
    text = report.split(f"\n## {section}", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in text.splitlines() if line.startswith(f"| {label} |")]
    assert len(rows) == 1, f"expected one row {label!r}, found {len(rows)}"
    return [c.strip() for c in rows[0].strip("|").split("|")]


def _first_number(text: str) -> float:
    return float(text.split()[0].rstrip("%"))


def _check_report_against_cells(report: str, written: dict) -> None:
    """The numbers printed in REPORT.md recomputed from results.json's cells (Tables 1 and 3, the checks)."""
    from table1 import LABELS

    cells = written["cells"]
    for name in ("none", "random", "lw", "owr", "absent"):  # Table 1: reward and win of each row
        row = _row(report, "Table 1", LABELS[name])
        assert _first_number(row[3]) == pytest.approx(round(cells[f"t1/{name}"]["mean_return"], 2))
        assert _first_number(row[4]) == pytest.approx(round(100 * cells[f"t1/{name}"]["win_rate"], 1))
    clean = cells["t1/none"]["mean_return"]
    for name, key in (("djsma+owr", "t2/djsma+owr"), ("djsma+owr_obs", "t2/djsma+owr_obs")):  # Table 3
        reduction = clean - cells[key]["mean_return"]
        row = _row(report, "Table 3", name)
        assert _first_number(row[3]) == pytest.approx(round(reduction, 2))
        assert _first_number(row[4]) == pytest.approx(round(cells[key]["mean_l1"], 2))
        assert written["derived"][name]["reward_reduction"] == pytest.approx(reduction)
    checks = {c["claim"]: c for c in written["derived"]["checks"]}
    # a check's verdict is the comparison it names, on this run's cells
    assert checks["clean team >= 95% win"]["holds"] == (cells["t1/none"]["win_rate"] >= 0.95)
    assert checks["OWR direct control <= 1% win"]["holds"] == (cells["t1/owr"]["win_rate"] <= 0.01)
    assert checks["d-JSMA+OWR <= 1% win"]["holds"] == (cells["t2/djsma+owr"]["win_rate"] <= 0.01)
    for check in checks.values():  # a failing claim gives its reason, a holding one none
        assert bool(check["why_not"]) == (not check["holds"])


def test_paper_writes_the_report_and_reuses_finished_cells(tmp_path, capsys):
    from paper import paper

    team, advs = _files(tmp_path)
    cfg = _cfg(tmp_path, team, advs)
    first = paper(cfg)
    out = tmp_path / "paper"
    report = (out / "REPORT.md").read_text()
    for heading in ("Table 1", "Table 2", "Table 3", "FGSM and it-FGSM", "continuous features only"):
        assert heading in report
    for figure in ("jsma_theta.png", "fgsm_epsilon.png", "l1_distribution.png", "gradient_heatmap.png"):
        assert (out / figure).stat().st_size > 0
    written = json.loads((out / "results.json").read_text())
    n_cells = len(written["cells"])
    assert first["meta"]["cells_run"] == n_cells and written["meta"]["cells_reused"] == 0
    assert written["cells"]["t2/djsma+owr"]["attacked_steps"] > 0
    assert not list(out.rglob("*.tmp"))
    assert "victim alive: all / wins" in report and "why not (from this run)" in report
    _check_report_against_cells(report, written)
    # a second run reuses everything; a cell without its completion mark runs again, and so does
    # one an older version finished without a field the report reads
    (out / "cells" / "t2" / "jsma0.5+lw" / "cell.json").unlink()
    old = out / "cells" / "t1" / "absent" / "results.json"
    summary = json.loads(old.read_text())
    del summary["survival_rate"]
    old.write_text(json.dumps(summary))
    capsys.readouterr()
    second = paper(cfg)
    progress = [line for line in capsys.readouterr().out.splitlines() if line.startswith("[")]
    assert "about 0.0 min left" in progress[-1] and "about 0.0 min left" in progress[-2]  # reused cells cost nothing
    assert second["meta"]["cells_run"] == 2 and second["meta"]["cells_reused"] == n_cells - 2
    assert second["cells"]["t1/none"] == first["cells"]["t1/none"]
    # other settings are not reused
    third = paper(_cfg(tmp_path, team, advs, **{"episodes.table1": 4}))
    assert third["meta"]["cells_run"] == 9  # the Table 1 rows
    # nor a checkpoint retrained in place: every cell that used the OWR_OBS adversary runs again
    env = tma.make_env("3m", num_envs=1)
    save_adversary(advs["owr_obs"], make_adversary_network(env.layout.size, env.n_actions, [16]), map_name="3m",
                   victim=0, obs_dim=env.layout.size, n_actions=env.n_actions, num_cells=[16], lambda_=0.05,
                   team=str(team))
    fourth = paper(_cfg(tmp_path, team, advs, **{"episodes.table1": 4}))
    assert fourth["meta"]["cells_run"] == 1 + 2  # t1/owr_obs, t2/jsma0.5+owr_obs, t2/djsma+owr_obs


@pytest.mark.parametrize("override, error, message", [
    ({"targets": ["lw", "worst"]}, ValueError, "unknown target policy"),
    ({"thetas": [0.0]}, ValueError, "theta must be > 0"),
    ({"djsma_thetas": []}, ValueError, "at least one"),
    ({"epsilons": [-0.1]}, ValueError, "epsilon must be >= 0"),
    ({"victim": 3}, ValueError, "outside the team"),
])
def test_paper_refuses_bad_settings_before_any_battle(tmp_path, override, error, message):
    from paper import paper

    team, advs = _files(tmp_path)
    with pytest.raises(error, match=message):
        paper(_cfg(tmp_path, team, advs, **override))
    assert not (tmp_path / "paper" / "cells").exists()


def test_paper_refuses_checkpoints_of_another_map(tmp_path):
    from paper import paper

    team, advs = _files(tmp_path, "3m")
    _, advs_8m = _files(tmp_path, "8m")
    with pytest.raises(CheckpointMismatchError, match="map"):
        paper(_cfg(tmp_path, team, {**advs, "ow": advs_8m["ow"]}))
    assert not (tmp_path / "paper" / "cells").exists()


def test_paper_retrains_everything_through_the_recipes(tmp_path):
    """retrain=true: the team, then OW and OWR, by the recipes, then the grid on them (tiny settings)."""
    from paper import paper

    tma.register_map(tma.MapSpec("test_3m_vs_2m", allies=("marine",) * 3, enemies=("marine",) * 2,
                                 episode_limit=40, spawn_gap=10.0), overwrite=True)
    cfg = _cfg(tmp_path, "unused", {k: "unused" for k in ("ow", "owr", "ow_obs", "owr_obs")}, retrain=True)
    cfg.retrain_team = ["map=test_3m_vs_2m", "total_steps=1200", "eval.interval=600", "eval.episodes=8",
                        "threads=1", "env.num_envs=8", "env.rollout_length=25"]
    cfg.retrain_adversary = ["total_steps=1200", "eval.interval=600", "eval.episodes=8", "buffer.warmup=200",
                             "threads=1", "env.num_envs=8", "network.num_cells=[16]"]
    result = paper(cfg)
    out = tmp_path / "paper"
    for name in ("team", "ow", "owr", "ow_obs", "owr_obs"):
        assert (out / "train" / name / "best.safetensors").exists()
    assert result["meta"]["team"].endswith("train/team/best.safetensors")
    from torchrl_marl_attack.pretrained import load_adversary, read_metadata  # the battle the team was trained for
    assert read_metadata(out / "train" / "team" / "best.safetensors")["enemy_ai"] == "sticky"
    assert load_adversary(out / "train" / "owr" / "best.safetensors").metadata["enemy_ai"] == "sticky"
    assert (out / "REPORT.md").exists()

    def learning_rates(name):
        rows = (out / "train" / name / "adversary" / "scalars" / "train" / "lr.csv").read_text().split()
        return [float(row.split(",")[1]) for row in rows]

    assert len(set(learning_rates("ow"))) == 1  # the shipped OW's constant learning rate
    owr = learning_rates("owr")  # the shipped OWR's: linear decay toward optim.lr_end
    assert owr == sorted(owr, reverse=True) and owr[-1] < owr[0]


def test_paper_refuses_bad_settings_before_retraining(tmp_path):
    from paper import paper

    cfg = _cfg(tmp_path, "unused", {k: "unused" for k in ("ow", "owr", "ow_obs", "owr_obs")}, retrain=True,
               thetas=[-1.0])
    with pytest.raises(ValueError, match="theta must be > 0"):
        paper(cfg)
    assert not (tmp_path / "paper" / "train").exists()


def test_same_l1_comparison_interpolates_the_fixed_theta_curve():
    from paper import same_l1_comparison

    curve = [{"mean_l1": 6.0, "mean_return": 10.0}, {"mean_l1": 2.0, "mean_return": 14.0}]  # unsorted on purpose
    at = lambda l1, reward: same_l1_comparison({"mean_l1": l1, "mean_return": reward}, curve)[0]  # noqa: E731
    assert at(4.0, 11.9) and not at(4.0, 12.1)  # the curve gives 12.0 at L1 4
    assert at(1.0, 13.9) and not at(1.0, 14.1)  # cheaper than every fixed theta: must beat the cheapest
    assert not at(7.0, 1.0)  # beyond the curve: undecided, so not claimed


def test_the_report_names_shipped_checkpoints_as_a_reader_passes_them():
    from paper import shown_path

    from torchrl_marl_attack.pretrained import pretrained_adversary_path, pretrained_path

    assert shown_path(pretrained_path("qmix_2s3z")) == "pretrained:qmix_2s3z"
    assert shown_path(pretrained_adversary_path("owr_2s3z")) == "pretrained:owr_2s3z"
    assert shown_path(str(Path.cwd() / "outputs" / "x.safetensors")) == str(Path("outputs") / "x.safetensors")
