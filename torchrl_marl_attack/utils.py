"""Small helpers shared by the recipes: atomic file writes, the process's allocator."""

from __future__ import annotations

import ctypes
import json
import os
import platform
import tempfile
from pathlib import Path

import torch

__all__ = ["atomic_write", "atomic_torch_save", "atomic_json", "read_json", "keep_freed_memory"]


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


def read_json(path):
    """A JSON file, or a gzip-compressed one (``.gz``: how the docs keep a run's ``results.json`` beside its page).

    Example:
        >>> import gzip, json, tempfile, os
        >>> path = os.path.join(tempfile.mkdtemp(), "results.json.gz")
        >>> open(path, "wb").write(gzip.compress(json.dumps({"cells": []}).encode(), mtime=0)) > 0
        True
        >>> read_json(path)
        {'cells': []}
    """
    path = Path(path)
    if path.suffix == ".gz":
        import gzip

        return json.loads(gzip.decompress(path.read_bytes()).decode())
    return json.loads(path.read_text())


_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)
_KEPT: bool | None = None


def keep_freed_memory(mmap_threshold: int = 32 << 20, trim_threshold: int = 256 << 20) -> bool:
    """Keeps the memory of freed tensors in the process, so that the next tensors reuse it without page faults.

    Why: PyTorch's CPU allocator has no cache of its own, and glibc's malloc serves blocks above its mmap
    threshold (128 KiB at first, raised up to 32 MiB as such blocks are freed) with fresh pages, and gives
    the top of its heap back to the OS above its trim threshold; a JSMA iteration or a batched step makes
    and drops many temporaries of a few MiB, each then faulting its pages in again. On this project's
    2-core VM a page fault is dear: eager JSMA measured about 3x faster with this (``tests/test_utils.py``
    counts the page faults: 1-3k against 130-160k for three calls). The ecosystem's way is to preload
    jemalloc or tcmalloc (``LD_PRELOAD``, PyTorch's CPU performance guide); this sets glibc's two thresholds
    through ``mallopt`` instead, from Python, with nothing to install.

    The price: up to ``trim_threshold`` bytes of freed memory stay with the process, and blocks below
    ``mmap_threshold`` come from its heap. Like ``torch.set_num_threads`` it changes the whole process; the
    package's runners (:func:`~torchrl_marl_attack.experiments.evaluate_attack`, the training loops) call it.

    Returns:
        whether the thresholds are set: False off glibc (macOS, Windows, musl), and where the environment
        sets ``MALLOC_MMAP_THRESHOLD_``, ``MALLOC_TRIM_THRESHOLD_`` or ``MALLOC_TOP_PAD_`` (that choice
        stands), or ``LD_PRELOAD`` names another allocator. Only the first call acts.

    Example:
        >>> from torchrl_marl_attack.utils import keep_freed_memory
        >>> keep_freed_memory() in (True, False)
        True
    """
    global _KEPT
    for name, value in (("mmap_threshold", mmap_threshold), ("trim_threshold", trim_threshold)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"{name} must be a number of bytes >= 0, got {value!r}")
    if _KEPT is not None:
        return _KEPT
    user_set = any(os.environ.get(k) for k in ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_"))
    preloaded = any(a in os.environ.get("LD_PRELOAD", "") for a in ("jemalloc", "tcmalloc", "mimalloc"))
    if user_set or preloaded or platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        _KEPT = False
        return _KEPT
    try:
        libc = ctypes.CDLL("libc.so.6")
        _KEPT = bool(libc.mallopt(_M_MMAP_THRESHOLD, mmap_threshold)) and bool(libc.mallopt(_M_TRIM_THRESHOLD,
                                                                                           trim_threshold))
    except (OSError, AttributeError):
        _KEPT = False
    return _KEPT
