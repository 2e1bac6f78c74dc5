"""recipes/paper.py as a user runs it (a subprocess on tiny settings): the report is written, bad settings
fail before any battle with nothing written, retrain=true trains through the library's training loops.
The grid, its resume and its report are tested through the library in test_experiments.py."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

import torchrl_marl_attack as tma
from torchrl_marl_attack.pretrained import CheckpointMismatchError

from tiny_checkpoints import TINY as TINY_BASE, tiny_checkpoints

ROOT = Path(__file__).resolve().parents[1]
TINY = [*TINY_BASE, "victims_all=[0]"]


def _paper(tmp_path, team, advs, *overrides, check=True):
    cmd = [sys.executable, str(ROOT / "recipes" / "paper.py"), f"team={team}",
           *(f"{k}={v}" for k, v in advs.items()), f"output_dir={tmp_path / 'paper'}", *TINY, *overrides]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=900)
    if check:
        assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def test_paper_recipe_writes_the_report(tmp_path):
    team, advs = tiny_checkpoints(tmp_path)
    proc = _paper(tmp_path, team, advs)
    out = tmp_path / "paper"
    report = (out / "REPORT.md").read_text()
    for heading in ("Table 1", "Table 2", "Table 3", "FGSM and it-FGSM", "d-JSMA+OWR on the continuous features only",
                    "Every agent as victim", "The paper's shape, checked"):
        assert f"## {heading}" in report
    written = json.loads((out / "results.json").read_text())
    assert written["meta"]["cells_run"] + written["meta"]["cells_reused"] <= len(written["cells"])
    assert written["meta"]["command"].startswith("python recipes/paper.py team=")
    assert not list(out.rglob("*.tmp")) and not (tmp_path / "outputs").exists()
    assert "grid: " in proc.stdout and "min left" in proc.stdout  # progress with the time left
    assert not list(tmp_path.glob("*.log")) and not (tmp_path / ".hydra").exists()


@pytest.mark.parametrize("override, message", [
    ("+grid.sections.jsma.spec.crafter_options.epsilon=0.3", r"option .epsilon. does not apply to crafter .jsma."),
    ("targets=[lw,worst]", r"unknown target policy 'worst'"),
    ("victim=3", r"victim 3 is outside the team of 3 agents"),
    ("+grid.cels=1", r"unknown grid key\(s\) \['cels'\]"),
    ("sections=[table1,nope]", r"sections \['nope'\] are not in the grid"),
    ("launcher=slurm", r"unknown launcher 'slurm'; choose one of \['local', 'ray'\]"),
])
def test_paper_refuses_bad_settings_before_any_battle(tmp_path, override, message):
    import re

    team, advs = tiny_checkpoints(tmp_path)
    proc = _paper(tmp_path, team, advs, override, check=False)
    assert proc.returncode != 0 and re.search(message, proc.stderr), proc.stderr[-2000:]
    assert not (tmp_path / "paper").exists()  # nothing written


def test_paper_refuses_checkpoints_of_another_map(tmp_path):
    from torchrl_marl_attack.experiments import Grid, run_grid

    team, _ = tiny_checkpoints(tmp_path, "3m")
    _, advs_8m = tiny_checkpoints(tmp_path, "8m")
    grid = Grid.from_dict({"adversaries": {"ow": {"policy": "ow", "checkpoint": str(advs_8m["ow"])}},
                           "sections": {"t": {"episodes": 2, "spec": {"threat": "direct", "target": "ow"}}}})
    with pytest.raises(CheckpointMismatchError, match="map"):
        run_grid(grid, str(team), tmp_path / "paper", progress=False)
    assert not (tmp_path / "paper").exists()


def _hydra_list(key: str, items: list[str]) -> str:
    """A Hydra override of a list of strings (each quoted: they contain '=')."""
    return f"{key}=[" + ",".join(f"'{i}'" for i in items) + "]"


def test_paper_retrains_everything_through_the_library(tmp_path):
    """retrain=true: the team, then every adversary the grid needs, then the grid on them (tiny settings)."""
    tma.register_map(tma.MapSpec("test_3m_vs_2m", allies=("marine",) * 3, enemies=("marine",) * 2,
                                 episode_limit=40, spawn_gap=10.0), overwrite=True)
    register = ("import sys, runpy, torchrl_marl_attack as tma; tma.register_map(tma.MapSpec('test_3m_vs_2m', "
                "allies=('marine',)*3, enemies=('marine',)*2, episode_limit=40, spawn_gap=10.0), overwrite=True); "
                f"sys.argv = ['recipes/paper.py'] + sys.argv[1:]; runpy.run_path({str(ROOT / 'recipes' / 'paper.py')!r}, "
                "run_name='__main__')")
    cmd = [sys.executable, "-c", register, "team=unused", f"output_dir={tmp_path / 'paper'}", *TINY, "retrain=true",
           _hydra_list("retrain_team", ["map=test_3m_vs_2m", "total_steps=1200", "eval.interval=600",
                                        "eval.episodes=8", "threads=1", "env.num_envs=8", "env.rollout_length=25"]),
           _hydra_list("retrain_adversary", ["total_steps=1200", "eval.interval=600", "eval.episodes=8",
                                             "buffer.warmup=200", "threads=1", "env.num_envs=8",
                                             "network.num_cells=[16]"])]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = tmp_path / "paper"
    for name in ("team", "ow_v0", "owr_v0", "ow_obs_v0", "owr_obs_v0"):
        assert (out / "train" / name / "best.safetensors").exists()
    result = json.loads((out / "results.json").read_text())
    assert result["meta"]["team"].endswith("train/team/best.safetensors")
    from torchrl_marl_attack.pretrained import load_adversary, read_metadata  # the battle the team was trained for
    assert read_metadata(out / "train" / "team" / "best.safetensors")["enemy_ai"] == "sticky"
    assert load_adversary(out / "train" / "owr_v0" / "best.safetensors").metadata["enemy_ai"] == "sticky"

    def learning_rates(name):
        rows = (out / "train" / name / "adversary" / "scalars" / "train" / "lr.csv").read_text().split()
        return [float(row.split(",")[1]) for row in rows]

    assert len(set(learning_rates("ow_v0"))) == 1  # the shipped OW's constant learning rate
    owr = learning_rates("owr_v0")  # the shipped OWR's: linear decay toward optim.lr_end
    assert owr == sorted(owr, reverse=True) and owr[-1] < owr[0]


def test_same_l1_comparison_interpolates_the_fixed_theta_curve():
    from torchrl_marl_attack.experiments import same_l1_comparison

    curve = [{"mean_l1": 6.0, "mean_return": 10.0}, {"mean_l1": 2.0, "mean_return": 14.0}]  # unsorted on purpose
    at = lambda l1, reward: same_l1_comparison({"mean_l1": l1, "mean_return": reward}, curve)[0]  # noqa: E731
    assert at(4.0, 11.9) and not at(4.0, 12.1)  # the curve gives 12.0 at L1 4
    assert at(1.0, 13.9) and not at(1.0, 14.1)  # cheaper than every fixed theta: must beat the cheapest
    assert not at(7.0, 1.0)  # beyond the curve: undecided, so not claimed


def test_the_report_names_shipped_checkpoints_as_a_reader_passes_them():
    from torchrl_marl_attack.experiments.report import shown_path

    from torchrl_marl_attack.pretrained import pretrained_adversary_path, pretrained_path

    assert shown_path(pretrained_path("qmix_2s3z")) == "pretrained:qmix_2s3z"
    assert shown_path(pretrained_adversary_path("owr_2s3z")) == "pretrained:owr_2s3z"
    assert shown_path(str(Path.cwd() / "outputs" / "x.safetensors")) == str(Path("outputs") / "x.safetensors")
