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


def _imports(path: Path) -> set[str]:
    import ast

    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    return names


def test_the_layers_do_not_import_upwards():
    """attacks/ is below defences/, training/ and experiments/ (a defence is measured against attacks, never the
    other way), so no module of attacks/ imports them, not even inside a function: no import cycle."""
    above = ("torchrl_marl_attack.defences", "torchrl_marl_attack.training", "torchrl_marl_attack.experiments")
    offenders = {str(p.relative_to(ROOT)): sorted(m for m in _imports(p) if m.startswith(above))
                 for p in sorted((ROOT / "torchrl_marl_attack" / "attacks").glob("*.py"))}
    offenders = {k: v for k, v in offenders.items() if v}
    assert not offenders, offenders
