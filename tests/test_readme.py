"""The README's quick start runs as written (with fewer battles): every fenced block after a
``<!-- quickstart -->`` marker."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
#: fewer battles than the README's, and for the paper grid one section: the same commands, quickly
FEWER = [(re.compile(r"episodes=\d+"), "episodes=2")]
EXTRA = {"paper": ["sections=[table1]", "episodes.table1=2", "figures=false", "gif=false"],
         "robustness": ["victims=[0]", "sections=[direct,djsma]", "figures=false"]}


def quickstart_blocks() -> list[tuple[str, str]]:
    text = README.read_text()
    return re.findall(r"<!-- quickstart -->\s*```(\w+)\n(.*?)```", text, flags=re.S)


def test_the_readme_is_short_and_has_a_quick_start():
    assert len(README.read_text().splitlines()) <= 300
    kinds = [k for k, _ in quickstart_blocks()]
    assert kinds.count("bash") >= 3 and "python" in kinds


@pytest.mark.slow
@pytest.mark.parametrize("index", range(len(quickstart_blocks())))
def test_a_quick_start_block_runs(index, tmp_path):
    kind, code = quickstart_blocks()[index]
    for pattern, repl in FEWER:
        code = pattern.sub(repl, code)
    if kind == "python":
        exec(compile(code, "README.md quick start", "exec"), {})
        return
    tma = Path(sys.executable).parent / "tma"
    for line in filter(None, (line.split("#")[0].strip() for line in code.splitlines())):
        argv = shlex.split(line)
        assert argv[0] == "tma", line
        argv = [str(tma), *argv[1:], *EXTRA.get(argv[1], [])]
        if not any(a.startswith("output_dir=") for a in argv):
            argv.append(f"output_dir={tmp_path / 'out'}")
        run = subprocess.run(argv, cwd=tmp_path, capture_output=True, text=True, timeout=900)
        assert run.returncode == 0, (line, run.stdout[-2000:], run.stderr[-3000:])
