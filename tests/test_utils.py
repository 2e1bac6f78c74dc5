"""The process-level helpers of torchrl_marl_attack.utils."""

import os
import platform
import subprocess
import sys

import pytest

from torchrl_marl_attack.utils import keep_freed_memory

# Eager JSMA calls (its pair pass makes and drops temporaries of a MiB per chunk of inputs): with glibc's
# defaults every call faults pages in again, with keep_freed_memory() the calls after the first reuse them.
_FAULTS = """
import resource, sys, torch
if sys.argv[1] == "kept":
    from torchrl_marl_attack.utils import keep_freed_memory
    assert keep_freed_memory()
from torchrl_marl_attack.attacks import JSMA, stateless_q
torch.manual_seed(0)
net = torch.nn.Sequential(torch.nn.Linear(96, 64), torch.nn.ReLU(), torch.nn.Linear(64, 11))
x, target = torch.rand(256, 96) * 2 - 1, torch.randint(11, (256,))
q_fn, jsma = stateless_q(net)(None), JSMA(theta=0.5, max_iter=10)
jsma(x, target, q_fn)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(3):
    jsma(x, target, q_fn)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""

glibc_only = pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
                                reason="glibc's mallopt")


def _faults(mode: str, **env) -> int:
    environ = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    out = subprocess.run([sys.executable, "-c", _FAULTS, mode], capture_output=True, text=True, check=True,
                         env={**environ, **env})
    return int(out.stdout.split()[-1])


@glibc_only
def test_kept_memory_is_reused_without_page_faults():
    # the baseline is glibc's default thresholds held fixed (128 KiB): left free, glibc may raise them after the
    # warm-up call's frees and fault nothing more (measured once: 0 page faults), which compares nothing
    default = _faults("default", MALLOC_MMAP_THRESHOLD_="131072", MALLOC_TRIM_THRESHOLD_="131072")
    kept = _faults("kept")
    # measured on glibc 2.36: 131-157k page faults with the defaults, 1.2-3.3k kept
    assert kept * 10 < default, (default, kept)


@pytest.mark.parametrize("env", [{"MALLOC_TRIM_THRESHOLD_": "1000000"}, {"LD_PRELOAD": "/usr/lib/libjemalloc.so.2"}])
def test_the_users_allocator_settings_stand(monkeypatch, env):
    import torchrl_marl_attack.utils as utils

    monkeypatch.setattr(utils, "_KEPT", None)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    called = []
    monkeypatch.setattr(utils.ctypes, "CDLL", lambda *a: called.append(a))  # would fail if mallopt were reached
    assert keep_freed_memory() is False and not called


def test_bad_thresholds_are_refused(monkeypatch):
    import torchrl_marl_attack.utils as utils

    monkeypatch.setattr(utils, "_KEPT", None)
    monkeypatch.setattr(utils.platform, "system", lambda: "NotLinux")  # nothing is set even if the check passed
    for bad in (-1, 1.5, True, "32M"):
        with pytest.raises(ValueError, match="mmap_threshold must be a number of bytes"):
            keep_freed_memory(mmap_threshold=bad)
    assert keep_freed_memory() is False
