"""Eager kernels that a compiled battle step calls as they are, so that it rounds as the eager one.

``torch.compile`` (inductor) fuses elementwise work into its own loops. For most of the battle's
ops that changes nothing in the result, but not for two: eager float32 ``sqrt`` on the CPU build
is not correctly rounded for about one input in six (MKL's vector math) while inductor's is, and
``linalg.vector_norm`` and ``sum`` reduce in their own order (``python tools/eager_cpu_facts.py
--compile``); the battle writes its sums over units as explicit adds in eager's order where that
order is verified (AVX2), and takes eager's own sum, :func:`eager_sum_last`, where it is not.
Registered as custom operators they stay opaque to the compiler: it calls the eager kernel, and a
compiled step replays the eager trajectories bit for bit (``tests/test_battle.py``).

    >>> import torch
    >>> x = torch.tensor([2.0, 9.0])
    >>> torch.equal(eager_sqrt(x), x.sqrt())
    True
"""

from __future__ import annotations

import torch

__all__ = ["eager_sqrt", "eager_norm", "eager_sum_last"]


@torch.library.custom_op("torchrl_marl_attack::eager_sqrt", mutates_args=())
def eager_sqrt(x: torch.Tensor) -> torch.Tensor:
    """``torch.sqrt(x)``, the eager kernel even inside compiled code."""
    return torch.sqrt(x)


@eager_sqrt.register_fake
def _(x):
    return torch.empty_like(x)


@torch.library.custom_op("torchrl_marl_attack::eager_norm", mutates_args=())
def eager_norm(x: torch.Tensor) -> torch.Tensor:
    """``x.norm(dim=-1)``, the eager kernel even inside compiled code."""
    return x.norm(dim=-1)


@eager_norm.register_fake
def _(x):
    return x.new_empty(x.shape[:-1])


@torch.library.custom_op("torchrl_marl_attack::eager_sum_last", mutates_args=())
def eager_sum_last(x: torch.Tensor) -> torch.Tensor:
    """``x.sum(-1)`` of a contiguous ``x``, the eager kernel (its summation order) even inside compiled code."""
    return x.contiguous().sum(-1)


@eager_sum_last.register_fake
def _(x):
    return x.new_empty(x.shape[:-1])
