"""The built wheel is the whole tool: its recipes' configs, the checkpoints and the ``tma`` command, run with no
checkout present."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out),
                    str(ROOT)], check=True, capture_output=True, timeout=600)
    (built,) = out.glob("torchrl_marl_attack-*.whl")
    return built


def test_the_wheel_holds_the_configs_checkpoints_and_the_command(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for name in ("torchrl_marl_attack/recipes/config/paper.yaml", "torchrl_marl_attack/recipes/config/grid/paper.yaml",
                 "torchrl_marl_attack/recipes/config/env/vmas_navigation.yaml",
                 "torchrl_marl_attack/recipes/config/robustness.yaml", "torchrl_marl_attack/recipes/paper.py",
                 "torchrl_marl_attack/checkpoints/qmix_2s3z.safetensors", "torchrl_marl_attack/cli.py"):
        assert name in names, name
    entry_points = next(n for n in names if n.endswith("entry_points.txt"))
    assert "tma = torchrl_marl_attack.cli:main" in zipfile.ZipFile(wheel).read(entry_points).decode()


@pytest.mark.slow
def test_the_installed_wheel_runs_the_quick_start_outside_any_checkout(wheel, tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    # the dependencies from this environment, as a plain path (its .pth files, this checkout's editable
    # install among them, are not read): only the wheel's package is torchrl_marl_attack there
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          check=True, capture_output=True, text=True).stdout.strip()
    Path(site, "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "-q", str(wheel)],
                   check=True, capture_output=True, timeout=300)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    where = subprocess.run([str(python), "-c", "import torchrl_marl_attack as t; print(t.__file__)"], cwd=tmp_path,
                           env=env, check=True, capture_output=True, text=True).stdout
    assert where.startswith(str(venv)), where  # the installed copy, not this checkout
    run = subprocess.run([str(venv / "bin" / "tma"), "evaluate", "attack=perturb", "target=lw", "crafter=djsma",
                          "episodes=4", f"output_dir={tmp_path / 'out'}"], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    summary = json.loads((tmp_path / "out" / "results.json").read_text())
    assert summary["episodes"] == 4 and summary["attack"] == "perturb"
    bad = subprocess.run([str(venv / "bin" / "tma"), "nosuch"], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert bad.returncode == 2 and "unknown recipe 'nosuch'" in bad.stderr
