"""Small helpers shared by the recipes: atomic file writes."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import torch

__all__ = ["atomic_write", "atomic_torch_save", "atomic_json"]


def atomic_write(path, write) -> None:
    """Calls ``write(tmp_path)`` then renames the file onto ``path``: never half-written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; results and checkpoints are meant to be shared
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def atomic_torch_save(obj, path) -> None:
    """``torch.save`` through :func:`atomic_write` (load it with ``weights_only=True``)."""
    atomic_write(path, lambda tmp: torch.save(obj, tmp))


def atomic_json(obj, path, indent: int = 2) -> None:
    """JSON through :func:`atomic_write`."""

    def write(tmp):
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=indent)

    atomic_write(path, write)
