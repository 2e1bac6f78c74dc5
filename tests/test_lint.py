"""The lint (ruff, rules in ruff.toml: syntax errors and pyflakes) is clean over the package, tests, recipes,
benchmarks, examples and tools."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_ruff_is_clean():
    run = subprocess.run([sys.executable, "-m", "ruff", "check", "torchrl_marl_attack", "tests", "recipes", "benchmarks",
                          "examples", "tools"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-2000:]
