"""The victim's Jacobian for the crafters: autograd, an analytic one for a ReLU / GRU network, compiled; and
the helpers every crafter shares (the legal argmax, a row subset of a ``q_fn``).
"""

from __future__ import annotations

from typing import Callable

import torch

from torchrl_marl_attack.attacks.crafters._compile import _compiled_in_rows

__all__ = ["QFunction", "jacobian", "has_sequential_jacobian", "sequential_jacobian", "compiled_sequential_jacobian",
           "reindex", "gradient_free", "legal_argmax"]

QFunction = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def jacobian(q_fn: QFunction, x: torch.Tensor, index: torch.Tensor,
             weights: torch.Tensor | None = None, compile: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Q-values [M, n] and their Jacobian dQ/dx [M, n, D] for independent samples.

    With ``weights`` [M, k, n], the ``k`` weighted sums of the Jacobian's rows
    instead, ``weights @ dQ/dx`` [M, k, D]: JSMA needs only two (the target's
    gradient and the sum of the other legal actions'), five times cheaper than the
    11 rows of 2s3z.

    Uses ``q_fn.jacobian(x, index, weights)`` where the Q-function has one (analytic,
    fastest); otherwise one backward pass per row over the whole batch (samples do
    not interact), which measured faster than a ``vmap``-batched backward for a GRU.
    With ``compile``, ``q_fn.compiled_jacobian`` where it has one: the same function through
    ``torch.compile``, the same bits (:func:`stateless_q`'s ReLU Sequential has one; the GRU agent
    network's :meth:`~torchrl_marl_attack.modules.AgentQNetwork.agent_q_function` has only the eager
    ``jacobian``: compiling it is not done).
    """
    analytic = (compile and getattr(q_fn, "compiled_jacobian", None)) or getattr(q_fn, "jacobian", None)
    if analytic is not None:
        q, jac = analytic(x, index, weights)
        return q.detach(), jac.detach()
    with torch.enable_grad():
        x = x.detach().requires_grad_(True)
        q = q_fn(x, index)
        n = q.shape[-1]
        cotangents = [weights[:, k] for k in range(weights.shape[1])] if weights is not None else \
            [torch.nn.functional.one_hot(torch.full((q.shape[0],), k, device=q.device), n).to(q.dtype)
             for k in range(n)]
        rows = []
        for k, c in enumerate(cotangents):
            (g,) = torch.autograd.grad(q, x, grad_outputs=c, retain_graph=k < len(cotangents) - 1)
            rows.append(g)
    return q.detach(), torch.stack(rows, dim=1)


def has_sequential_jacobian(net: torch.nn.Module) -> bool:
    """Whether :func:`sequential_jacobian` handles ``net``."""
    return (isinstance(net, torch.nn.Sequential) and len(net) > 0
            and all(isinstance(m, (torch.nn.Linear, torch.nn.ReLU, torch.nn.Tanh)) for m in net))


def sequential_jacobian(net: torch.nn.Sequential, x: torch.Tensor,
                        weights: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor] | None:
    """Analytic ``(Q, dQ/dx)`` of an ``nn.Sequential`` of Linear / ReLU / Tanh layers.

    A forward pass that keeps each layer's local derivative, then one chain of
    batched matmuls from the output back to the input: no autograd. With
    ``weights`` [M, k, n], returns ``weights @ dQ/dx`` [M, k, D] (see :func:`jacobian`).
    Returns None for any other architecture.
    """
    if not has_sequential_jacobian(net):
        return None
    layers = list(net)
    with torch.no_grad():
        h, local = x, []  # ("w", weight [out, in]) or ("d", elementwise derivative [M, width])
        for m in layers:
            if isinstance(m, torch.nn.Linear):
                h = m(h)
                local.append(("w", m.weight))
            elif isinstance(m, torch.nn.ReLU):
                local.append(("d", (h > 0).to(h.dtype)))
                h = torch.relu(h)
            else:
                h = torch.tanh(h)
                local.append(("d", 1 - h * h))
        jac = weights  # None: start from the identity
        for kind, d in reversed(local):
            if kind == "w":
                jac = d.expand(x.shape[0], *d.shape) if jac is None else jac @ d
            else:
                jac = torch.diag_embed(d) if jac is None else jac * d[:, None, :]
        return h, jac


_compiled_sequential = None


def compiled_sequential_jacobian(net: torch.nn.Sequential, x: torch.Tensor, weights: torch.Tensor | None = None):
    """:func:`sequential_jacobian` through ``torch.compile`` (once per process and network), dynamic in the
    samples: the gates fused with their products, the matmuls MKL's as in eager mode, the same bits
    (``tests/test_crafters.py``); 0.7x its time at 4096 inputs here. A network with a Tanh stays eager:
    inductor's tanh is not eager's to the bit."""
    global _compiled_sequential
    if any(isinstance(m, torch.nn.Tanh) for m in net):
        return sequential_jacobian(net, x, weights)
    if _compiled_sequential is None:
        _compiled_sequential = _compiled_in_rows(sequential_jacobian, rows=(1, 2))
    return _compiled_sequential(net, x, weights)


def reindex(q_fn: QFunction, rows: torch.Tensor) -> QFunction:
    """``q_fn`` seen through a subset: row ``k`` of the new index is sample ``rows[k]``."""

    def sub(x, index):
        return q_fn(x, rows[index])

    for name in ("jacobian", "compiled_jacobian"):
        analytic = getattr(q_fn, name, None)
        if analytic is not None:
            setattr(sub, name, lambda x, index, weights=None, analytic=analytic: analytic(x, rows[index], weights))
    if gradient_free(q_fn):
        sub.gradient_free = True
    return sub


def gradient_free(q_fn: QFunction) -> bool:
    """Whether ``q_fn`` answers values only (a query-only victim, :mod:`~torchrl_marl_attack.attacks.access`):
    the crafters then use its estimated ``q_fn.jacobian`` where they would call autograd."""
    return bool(getattr(q_fn, "gradient_free", False))


def legal_argmax(q: torch.Tensor, action_mask: torch.Tensor | None) -> torch.Tensor:
    """The victim's choice: argmax of ``q`` [M, n] over the legal actions."""
    if action_mask is None:
        return q.argmax(-1)
    return q.masked_fill(~action_mask, -torch.inf).argmax(-1)
