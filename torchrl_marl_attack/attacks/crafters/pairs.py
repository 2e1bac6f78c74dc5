"""JSMA's pair search: the pairwise saliency, the two-pass best pair (chunked, or compiled), and one iteration's
move (the admissible features, the pair, the step and its projection).
"""

from __future__ import annotations

import torch

from torchrl_marl_attack.attacks.crafters._compile import _compiled_in_rows

__all__ = ["pair_saliency", "best_pair"]


def pair_saliency(alpha: torch.Tensor, beta: torch.Tensor, admissible: torch.Tensor | None = None):
    """The paper's pairwise saliency map and perturbation direction.

    Args:
        alpha: dQ_target/dx [N, D].
        beta: sum over the other actions of dQ_k/dx [N, D].
        admissible: optional [N, D, D] bool of the pairs allowed.

    Returns:
        ``(S, d)`` both [N, D, D]: ``S[i, j] = 0`` where ``(a_i + a_j)(b_i + b_j) > 0``
        and ``-(a_i + a_j)(b_i + b_j)`` otherwise; ``d = sign(a_i + a_j)``. The
        diagonal (a feature paired with itself) is excluded.
    """
    a = alpha[:, :, None] + alpha[:, None, :]
    b = beta[:, :, None] + beta[:, None, :]
    prod = a * b
    s = torch.where(prod > 0, torch.zeros_like(prod), -prod)
    eye = torch.eye(alpha.shape[-1], dtype=torch.bool, device=alpha.device)
    s = s.masked_fill(eye, 0.0)
    if admissible is not None:
        s = s.masked_fill(~admissible, 0.0)
    return s, torch.sign(a)


def _partner_scores(up_alpha, down_alpha, beta, diagonal, exclusive=None):
    """Row-wise best saliency: for every feature i, the best score over partners j [C, D].

    The formula of :func:`pair_saliency` on the admissible pairs, written so that it
    is pure float arithmetic (which ``torch.compile`` vectorises; bool masks made it
    6x slower): ``up_alpha`` is ``alpha`` where the feature may increase and ``-inf``
    elsewhere, ``down_alpha`` is ``-alpha`` where it may decrease and ``-inf``
    elsewhere, ``diagonal`` [D, D] is ``-inf`` on the diagonal and 0 off it. An
    increase of both features scores ``relu(a_i + a_j) * relu(-(b_i + b_j))`` (zero
    unless the target gains and the others lose, as in the paper), a decrease the
    mirror image; ``exclusive`` [C, D] (float 0/1) forbids pairs of two new features
    when an L0 budget has one feature left.
    """
    b = beta[:, :, None] + beta[:, None, :]
    up = torch.relu(up_alpha[:, :, None] + up_alpha[:, None, :] + diagonal) * torch.relu(-b)
    down = torch.relu(down_alpha[:, :, None] + down_alpha[:, None, :] + diagonal) * torch.relu(b)
    s = torch.maximum(up, down)
    if exclusive is not None:
        s = s * (1 - exclusive[:, :, None] * exclusive[:, None, :])
    return s.amax(-1)


def _fused_partner_scores(up_alpha, down_alpha, beta, diagonal, exclusive=None):
    """:func:`_partner_scores` in fewer operations per pair, for ``torch.compile``: the same scores.

    Where ``b = beta_i + beta_j`` is negative only the increase can score (``relu(b)`` is 0), and where it is
    positive only the decrease: the score is ``relu(c) * |b|`` with ``c`` the sum of the direction's signed
    alphas (``relu(-b)`` and ``|b|`` are the same float; at ``b = 0`` both are 0). Ten vector operations per
    eight pairs instead of fourteen: 0.67x the compiled pass's time at 4096 inputs here. Not for eager mode:
    there ``torch.where`` on a random mask is an unvectorised loop, 5x slower than the two products.
    """
    b = beta[:, :, None] + beta[:, None, :]
    c = torch.where(b < 0, up_alpha[:, :, None] + up_alpha[:, None, :], down_alpha[:, :, None] + down_alpha[:, None, :])
    s = torch.relu(c + diagonal) * b.abs()
    if exclusive is not None:
        s = s * (1 - exclusive[:, :, None] * exclusive[:, None, :])
    return s.amax(-1)


def _signed_alphas(alpha, up, down):
    """``alpha`` where a feature may increase and ``-alpha`` where it may decrease, ``-inf`` elsewhere
    (the inputs of :func:`_partner_scores`)."""
    ninf = torch.full((), -torch.inf, dtype=alpha.dtype, device=alpha.device)
    return torch.where(up, alpha, ninf), torch.where(down, -alpha, ninf)


def _pair_rows(up_alpha, down_alpha, beta, exclusive, chunk: int | None, partner_scores=_partner_scores):
    """Every feature's best partner score [N, D] (``chunk``: samples per pass, None: one pass)."""
    N, D = up_alpha.shape
    diagonal = torch.zeros(D, D, dtype=up_alpha.dtype, device=up_alpha.device).fill_diagonal_(-torch.inf)
    if chunk is None:
        return partner_scores(up_alpha, down_alpha, beta, diagonal, exclusive)
    return torch.cat([partner_scores(up_alpha[k:k + chunk], down_alpha[k:k + chunk], beta[k:k + chunk], diagonal,
                                     None if exclusive is None else exclusive[k:k + chunk])
                      for k in range(0, N, chunk)])


def _first_max(values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``values.max(-1)``: the maximum of every row and the first index holding it (NaN counts as the maximum).

    Under ``torch.compile``, from ``amax`` and the least index equal to it: inductor's CPU code for ``max`` with
    its index is a scalar loop, the two vectorised reductions measured 0.6x the compiled JSMA step's time; in
    eager mode ``max`` itself (one kernel against four).
    """
    if not torch.compiler.is_compiling():
        return values.max(-1)
    best = values.amax(-1, keepdim=True)
    index = torch.arange(values.shape[-1], device=values.device)
    first = torch.where((values == best) | (values != values), index, values.shape[-1]).amin(-1)
    return best.squeeze(-1), first


def _pair_from_rows(rows, alpha, beta, up_alpha, down_alpha, exclusive):
    """The best feature (the first maximum of ``rows``), then its best partner: ``(score, i, j, direction)``."""
    score, i = _first_max(rows)
    # second pass: the best partner of the best feature, one row per sample (same float formula)
    b = beta.gather(1, i[:, None]) + beta
    su = torch.relu(up_alpha.gather(1, i[:, None]) + up_alpha) * torch.relu(-b)
    sd = torch.relu(down_alpha.gather(1, i[:, None]) + down_alpha) * torch.relu(b)
    s = torch.maximum(su, sd).scatter(1, i[:, None], 0.0)
    if exclusive is not None:
        s = s * (1 - exclusive.gather(1, i[:, None]) * exclusive)
    j = _first_max(s)[1]
    direction = torch.sign(alpha.gather(1, i[:, None]) + alpha.gather(1, j[:, None])).squeeze(1)
    return score, i, j, direction


_compiled_partner_scores = None


def _compiled_pair_pass():
    """:func:`_fused_partner_scores` through ``torch.compile``, once per process."""
    global _compiled_partner_scores
    if _compiled_partner_scores is None:
        _compiled_partner_scores = _compiled_in_rows(_fused_partner_scores, rows=(0, 1, 2, 4))
    return _compiled_partner_scores


def best_pair(alpha, beta, up, down, exclusive=None, compile: bool = False, chunk: int = 32):
    """The paper's best feature pair per sample, without the full [N, D, D] map.

    Args:
        alpha, beta: dQ_target/dx and the sum of the other (legal) actions' gradients [N, D].
        up, down: [N, D] bool, features that may increase / decrease.
        exclusive: optional [N, D] bool; pairs of two exclusive features are not admissible.
        compile: fuse the pair pass with ``torch.compile`` (several times faster on a
            CPU; a few seconds to compile, once per process).
        chunk: samples per pass in eager mode (small chunks stay in cache: 32 measured
            5x faster than 1024 at D = 96).

    Returns:
        ``(score, i, j, direction)`` [N] each: the best admissible saliency (0 when no
        pair is admissible), the pair (first maximum in row-major order, as an
        argmax over :func:`pair_saliency`'s flattened map) and ``sign(a_i + a_j)``.
    """
    if alpha.shape[0] == 0:
        empty = alpha.new_zeros(0, dtype=torch.long)
        return alpha.new_zeros(0), empty, empty, alpha.new_zeros(0)
    ex = None if exclusive is None or not exclusive.any() else exclusive.to(alpha.dtype)
    up_alpha, down_alpha = _signed_alphas(alpha, up, down)
    rows = (_pair_rows(up_alpha, down_alpha, beta, ex, None, _compiled_pair_pass()) if compile
            else _pair_rows(up_alpha, down_alpha, beta, ex, chunk))
    return _pair_from_rows(rows, alpha, beta, up_alpha, down_alpha, ex)


def _project(x_new, x0, feature_mask, max_linf: float | None, lo: float, hi: float):
    """Feature mask, Linf budget and bounds, in that order (all keep the earlier ones)."""
    x_new = torch.where(feature_mask, x_new, x0)
    if max_linf is not None:
        x_new = torch.minimum(torch.maximum(x_new, x0 - max_linf), x0 + max_linf)
    return x_new.clamp(lo, hi)


def _move_inputs(x, x0, alpha, feature_mask, lo: float, hi: float, max_linf: float | None, max_l0: int | None):
    """The features that may move, as the pair pass's inputs: ``(up_alpha, down_alpha, exclusive)``.

    Bounds, feature mask, the Linf budget; with an L0 budget, only changed features once it is spent and
    never two new ones when one is left (``exclusive`` [M, D] float 0/1, None without an L0 budget).
    """
    up = (x < hi) & feature_mask
    down = (x > lo) & feature_mask
    if max_linf is not None:
        up &= (x - x0) < max_linf - 1e-6
        down &= (x0 - x) < max_linf - 1e-6
    exclusive = None
    if max_l0 is not None:
        changed = x != x0
        left = max_l0 - changed.sum(-1, keepdim=True)  # features that may still change
        up &= changed | (left > 0)
        down &= changed | (left > 0)
        exclusive = (~changed & (left == 1)).to(alpha.dtype)  # one left: not two new features
    return *_signed_alphas(alpha, up, down), exclusive


def _move_step(x, x0, alpha, beta, up_alpha, down_alpha, exclusive, rows, theta, feature_mask, lo: float, hi: float,
               max_linf: float | None):
    """The best pair from the pair pass's ``rows``, a step of ``theta`` on both its features, the projection:
    ``(x_new, movable)``; ``movable`` [M] is False where no pair is admissible (``x_new`` is then ``x``)."""
    score, i, j, direction = _pair_from_rows(rows, alpha, beta, up_alpha, down_alpha, exclusive)
    movable = score > 0
    step = (direction * theta)[:, None]
    delta = torch.zeros_like(x).scatter_(1, i[:, None], step).scatter_(1, j[:, None], step)
    return _project(x + delta * movable[:, None], x0, feature_mask, max_linf, lo, hi), movable


_compiled_move = None


def _jsma_move(x, x0, alpha, beta, theta, feature_mask, lo: float, hi: float, max_linf: float | None,
               max_l0: int | None, compile: bool = False):
    """One JSMA iteration after the Jacobian, for every row: ``(x_new, movable)``.

    Three pieces: the admissible features (:func:`_move_inputs`), the pair pass (:func:`_partner_scores`),
    the pair and the step (:func:`_move_step`). With ``compile``, each piece is compiled on its own
    (``torch.compile``, once per process and kind of budget). Why not one compiled function: fused whole,
    the pair pass took the feature masks into its D x D loop and JSMA measured about 2x slower without a
    budget; in three pieces, 0.84-0.94x the time of the pair pass compiled alone with eager work around
    it (8 to 4096 inputs, with and without an L0 budget; ``benchmarks/jsma_versus.py``), the same bits
    (tests compare it with eager).
    """
    global _compiled_move
    if not compile:
        inputs, pair_pass, step = _move_inputs, _partner_scores, _move_step
    else:
        if _compiled_move is None:
            _compiled_move = (_compiled_in_rows(_move_inputs, rows=(0, 1, 2)),
                              _compiled_in_rows(_move_step, rows=(0, 1, 2, 3, 4, 5, 6, 7, 8)))
        (inputs, step), pair_pass = _compiled_move, _compiled_pair_pass()
    up_alpha, down_alpha, exclusive = inputs(x, x0, alpha, feature_mask, lo, hi, max_linf, max_l0)
    if exclusive is not None and not exclusive.any():  # no pair is exclusive: the cheaper pass
        exclusive = None
    rows = _pair_rows(up_alpha, down_alpha, beta, exclusive, None if compile else 32, pair_pass)
    return step(x, x0, alpha, beta, up_alpha, down_alpha, exclusive, rows, theta, feature_mask, lo, hi, max_linf)
