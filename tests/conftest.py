"""Shared fixtures: the shipped team and tiny untrained teams on files."""

from __future__ import annotations

import pytest

from tiny_checkpoints import tiny_checkpoints


@pytest.fixture
def tiny_teams(tmp_path):
    """``make(n, map_name="3m")``: ``n`` tiny untrained team checkpoints of ``map_name``, as paths (each with its
    four victim-0 adversaries beside it)."""

    def make(n: int, map_name: str = "3m") -> list[str]:
        paths = []
        for i in range(n):
            folder = tmp_path / f"team{i}_{map_name}"
            folder.mkdir()
            paths.append(str(tiny_checkpoints(folder, map_name)[0]))
        return paths

    return make


@pytest.fixture(scope="session")
def shipped_team():
    """The shipped 2s3z QMIX team, loaded once."""
    from torchrl_marl_attack.pretrained import load_pretrained

    return load_pretrained("qmix_2s3z")
