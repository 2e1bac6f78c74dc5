"""The documentation's code runs as written: every fenced ``python`` block of the tutorials."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parent.parent / "docs"
PAGES = sorted(DOCS.glob("tutorials/*.md"))


def python_blocks(page: Path) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", page.read_text(), flags=re.S | re.M)


@pytest.mark.parametrize("page", PAGES, ids=[p.stem for p in PAGES])
def test_the_tutorials_code_runs(page, capsys):
    blocks = python_blocks(page)
    assert blocks, f"{page} has no python block"
    namespace: dict = {}
    for block in blocks:
        exec(compile(block, str(page), "exec"), namespace)
    out = capsys.readouterr().out
    assert "victim took the target" in out or page.stem != "attack-your-torchrl-team"


def test_the_docs_build_strict(tmp_path):
    """The site builds with ``mkdocs build --strict``: a broken link, a page missing from the nav's files or an
    API reference that does not resolve fails here (and in CI)."""
    import subprocess
    import sys

    root = DOCS.parent
    run = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-d", str(tmp_path / "site")],
                         cwd=root, capture_output=True, text=True, timeout=600, env={**__import__("os").environ,
                                                                                     "NO_MKDOCS_2_WARNING": "1"})
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert (tmp_path / "site" / "reference" / "api" / "index.html").exists()


def test_no_work_diary_or_tracker_numbers_in_the_readme_and_docs():
    """A reader outside has neither the work diary nor the tracker: no "session 18", no "issue 15"."""
    pages = [DOCS.parent / "README.md", *sorted(DOCS.rglob("*.md"))]
    found = [(p.name, m.group(0)) for p in pages for m in re.finditer(r"(?i)\b(session|issue)[ -]\d+", p.read_text())]
    assert not found, found[:10]


def test_the_checkpoints_page_is_the_manifest():
    from torchrl_marl_attack.pretrained import manifest_markdown

    assert (DOCS / "reference" / "checkpoints.md").read_text() == manifest_markdown()


def test_the_registries_page_is_the_registries():
    """The docs' list of every extension point's entries and options is read from the registries (a crafter, a
    timing, ... registered or changed in the code changes the page, or this test fails)."""
    from torchrl_marl_attack.registry import registries_markdown

    assert (DOCS / "reference" / "registries.md").read_text() == registries_markdown()
