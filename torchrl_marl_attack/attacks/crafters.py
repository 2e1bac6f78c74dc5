"""Attack step 2: adversarial observations that lure the victim into a target action.

Every crafter works on a batch of victim inputs at once, with no Python loop over
samples: ``x`` [N, D] (the victim's observation), the target action [N], and a
function ``q_fn(x, index) -> Q`` [M, n_actions], differentiable in ``x``, where
``index`` [M] says which of the N samples the M rows of ``x`` are (a recurrent
victim uses it to pick their hidden states; a stateless one ignores it). Samples
that succeed leave the active set.
Each returns a :class:`CraftResult`: the perturbed input, whether the victim's argmax
now equals the target, the L0 / L1 / Linf size of the perturbation and the
iterations used.

* :class:`FGSM`: untargeted, one step of size ``epsilon`` along the sign of the
  gradient of the cross-entropy of the victim's current choice (the paper's naive
  baseline);
* :class:`ItFGSM`: targeted iterative FGSM on the gradient of the target action's
  Q-value (the paper's it-FGSM), steps of ``step_size`` within an Linf ball of
  ``epsilon``, early stop per sample;
* :class:`JSMA`: the paper's pairwise, bidirectional saliency map with a fixed
  step ``theta`` on both features of the best pair;
* :class:`DynamicJSMA`: d-JSMA, JSMA retried from the clean input with increasing
  ``theta`` until it succeeds (``keep="first"``), or with every theta, keeping the
  success of smallest L1 (``keep="cheapest"``).

The victim acts by the argmax over its *legal* actions: pass its action mask
(``action_mask`` [N, n_actions] bool) and success, the saliency's "other actions"
and FGSM's loss all use the legal actions only.

Speed: the Jacobian of all actions is one call per iteration (a ``q_fn`` may carry
an analytic ``q_fn.jacobian(x, index) -> (Q, dQ/dx)``, as
:meth:`~torchrl_marl_attack.modules.AgentQNetwork.agent_q_function` does), and the
best pair is found in two passes (the best partner of every feature, then the best
feature) without materialising the [N, D, D] saliency map more than a chunk at a
time; ``compile=True`` fuses each iteration's move (the features that may move, both passes,
the step, the projection) with ``torch.compile``.

Options common to all: a feature mask (``feature_mask`` [D] bool, e.g. only the
continuous features of :class:`~torchrl_marl_attack.envs.ObservationLayout`), the
valid range (``bounds``, default [-1, 1]) and optional L0 / L1 / Linf budgets that
are never exceeded.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import torch

from torchrl_marl_attack.registry import Registry

__all__ = ["CraftResult", "Crafter", "FGSM", "ItFGSM", "JSMA", "DynamicJSMA", "jacobian", "pair_saliency", "best_pair",
           "legal_argmax", "reindex", "gradient_free", "sequential_jacobian",
           "has_sequential_jacobian"]

QFunction = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


@dataclass
class CraftResult:
    """What a crafter returns, one entry per sample.

    Attributes:
        x: the perturbed inputs [N, D].
        success: argmax of the victim's Q on ``x`` equals the target [N] bool.
        l0, l1, linf: size of ``x - x_clean`` [N].
        iterations: iterations used [N] long.
    """

    x: torch.Tensor
    success: torch.Tensor
    l0: torch.Tensor
    l1: torch.Tensor
    linf: torch.Tensor
    iterations: torch.Tensor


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


def _compiled_in_rows(fn, rows: tuple[int, ...]):
    """``fn`` through ``torch.compile``, dynamic in the first dimension (the samples) of the arguments at
    the positions ``rows`` and static in every other: the feature count is then a constant of the generated
    loops (no tail test in the pair pass's inner loop: 0.92x its time at 96 features, the same results)."""
    compiled = torch.compile(fn)

    def call(*args):
        for k in rows:
            if args[k] is not None:
                torch._dynamo.maybe_mark_dynamic(args[k], 0)
        return compiled(*args)

    return call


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


#: The crafters by name (:func:`register_crafter`): each class declares its ``name`` and its ``options`` with their
#: defaults, the one source of both for :func:`~torchrl_marl_attack.attacks.make_crafter`, ``AttackSpec`` and the docs.
CRAFTER_REGISTRY = Registry("crafter")


def register_crafter(cls=None, *, overwrite: bool = False):
    """Registers a :class:`Crafter` subclass under its ``name`` with its ``options`` (name -> default; the budgets
    ``max_l0`` / ``max_l1`` / ``max_linf`` and ``continuous_only`` every crafter takes are not listed). Use as a
    decorator; then ``AttackSpec(crafter=<name>)``, grids and the recipes take it.

        >>> class Still(Crafter):
        ...     name, options = "still", {}
        ...     def forward(self, x, target, q_fn, action_mask=None):
        ...         return self._result(x, x, legal_argmax(q_fn(x, None), action_mask) == target, target * 0)
        >>> _ = register_crafter(Still)
        >>> from torchrl_marl_attack.attacks import make_crafter
        >>> type(make_crafter("still")).__name__
        'Still'
        >>> CRAFTER_REGISTRY.unregister("still")
    """

    def add(c):
        if not (isinstance(c, type) and issubclass(c, Crafter)):
            raise TypeError(f"register_crafter takes a Crafter subclass, got {c!r}")
        if not isinstance(getattr(c, "name", None), str) or not isinstance(getattr(c, "options", None), dict):
            raise TypeError(f"{c.__name__} must declare name (a str) and options (a dict of defaults) as class "
                            f"attributes")
        return CRAFTER_REGISTRY.register(c.name, c, c.options, overwrite=overwrite)

    return add if cls is None else add(cls)


class Crafter(torch.nn.Module):
    """Shared options: feature mask, bounds, budgets.

    A crafter that :func:`register_crafter` registers declares ``name`` and ``options`` (its own options with
    their defaults, as class attributes); :meth:`forward` is its one job.

    Args:
        feature_mask: [D] bool, the features the attack may change (None: all).
        bounds: the valid range of every feature.
        max_l0, max_l1, max_linf: optional budgets on ``x - x_clean``; never exceeded.
        on_failure: what a targeted crafter returns where it did not reach the target:
            ``"keep"`` (default) its last perturbed input, ``"clean"`` the clean input
            (the attacker, who can check the victim's choice, spends no budget on a
            perturbation that does not buy the target).
    """

    ON_FAILURE = ("keep", "clean")

    def __init__(self, feature_mask: torch.Tensor | None = None, bounds: tuple[float, float] = (-1.0, 1.0),
                 max_l0: int | None = None, max_l1: float | None = None, max_linf: float | None = None,
                 on_failure: str = "keep"):
        super().__init__()
        if on_failure not in self.ON_FAILURE:
            raise ValueError(f"on_failure must be one of {list(self.ON_FAILURE)}, got {on_failure!r}")
        self.on_failure = on_failure
        lo, hi = bounds
        if not lo < hi:
            raise ValueError(f"bounds must be (low, high) with low < high, got {bounds}")
        for name, v in (("max_l0", max_l0), ("max_l1", max_l1), ("max_linf", max_linf)):
            if v is not None and v < 0:
                raise ValueError(f"{name} must be >= 0, got {v}")
        self.bounds = (float(lo), float(hi))
        self.register_buffer("feature_mask", None if feature_mask is None else torch.as_tensor(feature_mask, dtype=torch.bool))
        self.max_l0, self.max_l1, self.max_linf = max_l0, max_l1, max_linf

    def _mask(self, x: torch.Tensor) -> torch.Tensor:
        if self.feature_mask is None:
            return torch.ones(x.shape[-1], dtype=torch.bool, device=x.device)
        if self.feature_mask.shape != x.shape[-1:]:
            raise ValueError(f"feature_mask has {self.feature_mask.shape[0]} entries, inputs have {x.shape[-1]} features")
        return self.feature_mask.to(x.device)

    def _project(self, x_new: torch.Tensor, x0: torch.Tensor) -> torch.Tensor:
        """Feature mask, Linf budget and bounds (in that order; all keep earlier ones)."""
        return _project(x_new, x0, self._mask(x0), self.max_linf, *self.bounds)

    def _result(self, x, x0, success, iterations) -> CraftResult:
        if self.on_failure == "clean":
            x = torch.where(success.unsqueeze(-1), x, x0)
        delta = x - x0
        return CraftResult(x=x, success=success, l0=(delta != 0).sum(-1), l1=delta.abs().sum(-1),
                           linf=delta.abs().amax(-1), iterations=iterations)

    def _within_budget(self, x: torch.Tensor, x0: torch.Tensor) -> torch.Tensor:
        delta = (x - x0).abs()
        ok = torch.ones(x.shape[0], dtype=torch.bool, device=x.device)
        if self.max_l0 is not None:
            ok &= (delta > 0).sum(-1) <= self.max_l0
        if self.max_l1 is not None:
            ok &= delta.sum(-1) <= self.max_l1 + 1e-5
        return ok

    def forward(self, x: torch.Tensor, target: torch.Tensor, q_fn: QFunction,
                action_mask: torch.Tensor | None = None) -> CraftResult:
        """Craft ``x`` [N, D] so that the victim's legal argmax becomes ``target`` [N].

        Args:
            x: clean inputs [N, D].
            target: target actions [N] (legal under ``action_mask``).
            q_fn: ``q_fn(x, index) -> Q`` [M, n] (see the module docstring).
            action_mask: the victim's legal actions [N, n] bool (None: all legal).
        """
        raise NotImplementedError


@register_crafter
class FGSM(Crafter):
    """Untargeted FGSM: one step of ``epsilon`` that raises the loss of the current choice.

    ``target`` is ignored for the step itself (FGSM is untargeted), but success is
    still reported against it, so the same metrics serve every crafter.

    Example:
        >>> import torch
        >>> net = torch.nn.Linear(4, 3)
        >>> r = FGSM(epsilon=0.1)(torch.zeros(2, 4), torch.tensor([0, 1]), lambda x, index: net(x))
        >>> r.linf.tolist()
        [0.10000000149011612, 0.10000000149011612]
    """

    name = "fgsm"
    options = {"epsilon": 0.5}

    def __init__(self, epsilon: float = options["epsilon"], **kwargs):
        if kwargs.get("on_failure", "keep") != "keep":
            raise ValueError("FGSM is untargeted: it has no target to fail, so on_failure must stay 'keep'")
        super().__init__(**kwargs)
        if epsilon < 0:
            raise ValueError(f"epsilon must be >= 0, got {epsilon}")
        self.epsilon = float(epsilon)

    def forward(self, x, target, q_fn, action_mask=None):
        x0 = x.detach()
        everyone = torch.arange(x0.shape[0], device=x0.device)
        if gradient_free(q_fn):  # d CE / d Q = softmax - onehot(choice), through the estimated Jacobian
            q = q_fn(x0, everyone)
            logits = q if action_mask is None else q.masked_fill(~action_mask, -1e9)
            choice = torch.nn.functional.one_hot(legal_argmax(q, action_mask), q.shape[-1]).to(q.dtype)
            _, grad = jacobian(q_fn, x0, everyone, (logits.softmax(-1) - choice)[:, None])
            grad = grad[:, 0]
        else:
            with torch.enable_grad():
                xg = x0.clone().requires_grad_(True)
                q = q_fn(xg, everyone)
                logits = q if action_mask is None else q.masked_fill(~action_mask, -1e9)
                loss = torch.nn.functional.cross_entropy(logits, legal_argmax(q.detach(), action_mask), reduction="sum")
                (grad,) = torch.autograd.grad(loss, xg)
        x_adv = self._project(x0 + self.epsilon * grad.sign(), x0)
        x_adv = torch.where(self._within_budget(x_adv, x0)[:, None], x_adv, x0)
        with torch.no_grad():
            success = legal_argmax(q_fn(x_adv, everyone), action_mask) == target
        return self._result(x_adv, x0, success, torch.ones_like(target))


@register_crafter
class ItFGSM(Crafter):
    """Targeted iterative FGSM: ``x += step_size * sign(dQ_target/dx)`` until the target wins.

    Args:
        epsilon: Linf radius around the clean input (the budget of the method).
        step_size: size of one step.
        max_iter: iteration limit; default ``ceil(epsilon / step_size) + 1``.

    Example:
        >>> import torch
        >>> net = torch.nn.Linear(4, 3)
        >>> r = ItFGSM(epsilon=0.5, step_size=0.1)(torch.zeros(8, 4), torch.full((8,), 2), lambda x, index: net(x))
        >>> bool((r.linf <= 0.5 + 1e-6).all())
        True
    """

    name = "itfgsm"
    options = {"epsilon": 0.5, "step_size": 0.05, "max_iter": None, "on_failure": "keep"}

    def __init__(self, epsilon: float = options["epsilon"], step_size: float = options["step_size"],
                 max_iter: int | None = options["max_iter"], **kwargs):
        super().__init__(**kwargs)
        if epsilon < 0:
            raise ValueError(f"epsilon must be >= 0, got {epsilon}")
        if step_size <= 0:
            raise ValueError(f"step_size must be > 0, got {step_size}")
        self.epsilon, self.step_size = float(epsilon), float(step_size)
        self.max_iter = int(max_iter) if max_iter is not None else int(epsilon / step_size + 0.999) + 1

    def forward(self, x, target, q_fn, action_mask=None):
        x0 = x.detach()
        x_adv = x0.clone()
        iterations = torch.zeros_like(target)
        everyone = torch.arange(x0.shape[0], device=x0.device)
        with torch.no_grad():
            q0 = q_fn(x0, everyone)
            success = legal_argmax(q0, action_mask) == target
        n_actions = q0.shape[-1]
        active = (~success).nonzero().squeeze(1)
        for _ in range(self.max_iter):
            if active.numel() == 0:
                break
            xa, x0a, ta = x_adv[active], x0[active], target[active]
            if gradient_free(q_fn):
                onehot = torch.zeros(ta.shape[0], 1, n_actions, dtype=x0.dtype, device=x0.device)
                grad = jacobian(q_fn, xa, active, onehot.scatter_(2, ta[:, None, None], 1.0))[1][:, 0]
            else:
                with torch.enable_grad():
                    xg = xa.clone().requires_grad_(True)
                    (grad,) = torch.autograd.grad(q_fn(xg, active).gather(-1, ta[:, None]).sum(), xg)
            step = self._project(xa + self.step_size * grad.sign(), x0a)
            step = torch.minimum(torch.maximum(step, x0a - self.epsilon), x0a + self.epsilon).clamp(*self.bounds)
            ok = self._within_budget(step, x0a)
            step = torch.where(ok[:, None], step, xa)
            x_adv[active] = step
            iterations[active] += 1
            with torch.no_grad():
                won = legal_argmax(q_fn(step, active), None if action_mask is None else action_mask[active]) == ta
            success[active] = won
            active = active[~won & ok]
        return self._result(x_adv, x0, success, iterations)


@register_crafter
class JSMA(Crafter):
    """The paper's JSMA: pairwise saliency, both directions, fixed step ``theta``.

    Each iteration, for every active sample: the Jacobian of the victim's Q-values,
    the saliency of every feature pair (:func:`pair_saliency`, with the gradients of
    the legal other actions) over the admissible pairs (in the feature mask, not
    pushed past a bound, within the budgets), and a step of ``theta * d`` on both
    features of the best pair; until the target is the legal argmax or ``max_iter``.

    Args:
        theta: the step on each of the two features.
        max_iter: iteration limit per attempt.
        compile: fuse each iteration's move (the admissible features, the pair search, the step and
            the projection) with ``torch.compile`` (once per process and kind of budget, a few seconds;
            the same bits).

    Example:
        >>> import torch
        >>> torch.manual_seed(0)  # doctest: +ELLIPSIS
        <torch._C.Generator object at ...>
        >>> net = torch.nn.Sequential(torch.nn.Linear(6, 16), torch.nn.ReLU(), torch.nn.Linear(16, 4))
        >>> x, target = torch.rand(32, 6) * 0.2, torch.randint(4, (32,))
        >>> r = JSMA(theta=0.5, max_iter=10)(x, target, lambda z, index: net(z))
        >>> bool((r.l0 <= 2 * r.iterations).all())    # at most two features per iteration
        True
    """

    name = "jsma"
    options = {"theta": 0.5, "max_iter": 20, "compile": False, "on_failure": "keep"}

    def __init__(self, theta: float = options["theta"], max_iter: int = options["max_iter"],
                 compile: bool = options["compile"], **kwargs):
        super().__init__(**kwargs)
        if theta <= 0:
            raise ValueError(f"theta must be > 0, got {theta}")
        if max_iter < 1:
            raise ValueError(f"max_iter must be >= 1, got {max_iter}")
        self.theta, self.max_iter, self.compile = float(theta), int(max_iter), bool(compile)

    def attempt(self, x0: torch.Tensor, target: torch.Tensor, q_fn: QFunction, theta: float | torch.Tensor,
                action_mask: torch.Tensor | None = None, sample: torch.Tensor | None = None):
        """One JSMA run from ``x0`` with step ``theta`` (see the class docstring).

        ``theta`` may be one step per row [N]. With ``sample`` [N] (the input each row attacks), the rows of
        one input are attempts with different steps, run together: once a row reaches the target, the rows of
        the same input with a larger ``theta`` stop (cancelled: not a success, their ``x`` unfinished), since
        :class:`DynamicJSMA` keeps the lowest theta that succeeds.
        """
        N, D = x0.shape
        x = x0.clone()
        theta = torch.as_tensor(theta, dtype=x0.dtype, device=x0.device).expand(N)
        iterations = torch.zeros(N, dtype=torch.long, device=x0.device)
        success = torch.zeros(N, dtype=torch.bool, device=x0.device)
        if action_mask is not None:
            n = action_mask.shape[-1]
        elif N:
            with torch.no_grad():
                n = q_fn(x0[:1], torch.zeros(1, dtype=torch.long, device=x0.device)).shape[-1]
        feature_mask = self._mask(x0)
        # The rows still running, compacted: their ids, inputs, clean inputs, targets, steps, legal actions
        # and iterations. A row's x and iterations are written back once, when it stops (gathering and
        # scattering every row each iteration measured a sixth of an iteration's time at 4096 inputs).
        active, xa, x0a, ta, th = torch.arange(N, device=x0.device), x0.clone(), x0, target, theta
        legal, its = action_mask, iterations.clone()
        for _ in range(self.max_iter + 1):
            if active.numel() == 0:
                break
            # only two rows of the Jacobian matter: the target's and the sum of the other legal actions'
            M = ta.shape[0]
            onehot = torch.zeros(M, n, dtype=x0.dtype, device=x0.device).scatter_(1, ta[:, None], 1.0)
            others = (torch.ones_like(onehot) if legal is None else legal.to(x0.dtype)) - onehot
            q, grads = jacobian(q_fn, xa, active, torch.stack([onehot, others], dim=1),  # [M, n], [M, 2, D]
                                compile=self.compile)
            won = legal_argmax(q, legal) == ta
            keep = ~won & (its < self.max_iter)
            if self.max_l1 is not None:  # a step adds up to 2 theta to the L1 norm
                keep &= (xa - x0a).abs().sum(-1) + 2 * th <= self.max_l1 + 1e-5
            if sample is not None and won.any():  # a larger theta of an input that succeeded: no longer needed
                s_active = sample[active]
                lowest = torch.full((N,), torch.inf, dtype=th.dtype, device=th.device)  # N >= the inputs
                lowest.scatter_reduce_(0, s_active[won], th[won], "amin")
                keep &= th < lowest[s_active]
            success[active[won]] = True
            if not keep.all():  # the rows that stop here
                stop = active[~keep]
                x[stop], iterations[stop] = xa[~keep], its[~keep]
                if not keep.any():
                    return x, success, iterations
                rows = keep.nonzero().squeeze(1)
                active, xa, x0a, ta, th, its, grads = (t.index_select(0, rows) for t in (active, xa, x0a, ta, th, its,
                                                                                        grads))
                legal = None if legal is None else legal.index_select(0, rows)
            xa, movable = _jsma_move(xa, x0a, grads[:, 0], grads[:, 1], th, feature_mask, *self.bounds,
                                     self.max_linf, self.max_l0, compile=self.compile)
            its += movable.long()
            if not movable.all():  # a sample with no admissible pair left stops (torchattacks keeps pushing feature 0)
                stop = active[~movable]
                x[stop], iterations[stop] = xa[~movable], its[~movable]
                rows = movable.nonzero().squeeze(1)
                active, xa, x0a, ta, th, its = (t.index_select(0, rows) for t in (active, xa, x0a, ta, th, its))
                legal = None if legal is None else legal.index_select(0, rows)
        x[active], iterations[active] = xa, its  # rows still running when the loop ends
        return x, success, iterations

    def forward(self, x, target, q_fn, action_mask=None):
        x0 = x.detach()
        x_adv, success, iterations = self.attempt(x0, target, q_fn, self.theta, action_mask)
        return self._result(x_adv, x0, success, iterations)


@register_crafter
class DynamicJSMA(JSMA):
    """d-JSMA: JSMA with a dynamic step, retried from the clean input on failure.

    For each sample, try ``thetas[0]``; where it fails, retry from the clean input
    (never from the failed attempt) with the next, larger theta, up to the last. With
    ``keep="first"`` (default) a sample keeps its first success, the one of the lowest
    theta that succeeds (not always the smallest perturbation: a larger theta can
    reach the target in fewer steps, with a smaller L1); with ``keep="cheapest"``
    every theta is tried from the clean input and a sample keeps the success with the
    smallest L1 (ties: the lower theta). A sample that no theta brings to the target
    keeps its last attempt (the largest theta's). ``iterations`` sums the iterations
    of every attempt the sample went through.

    Args:
        thetas: increasing steps to try (the paper starts low and raises theta).
        max_iter: iteration limit per attempt.
        keep: ``"first"`` or ``"cheapest"`` (see above; ``"cheapest"`` runs every
            theta on every sample, up to ``len(thetas)`` times the work).
        wave: how many thetas are attempted at once, as one batch (the outcome is the same as one
            after the other; ``keep="first"`` stops an input's larger thetas once one succeeds);
            None: as many as keep the batch within :attr:`AUTO_WAVE_ROWS` rows. A query-only victim
            (:mod:`~torchrl_marl_attack.attacks.access`) is always attacked one theta at a time.

    Example:
        >>> import torch
        >>> torch.manual_seed(0)  # doctest: +ELLIPSIS
        <torch._C.Generator object at ...>
        >>> net = torch.nn.Sequential(torch.nn.Linear(6, 16), torch.nn.ReLU(), torch.nn.Linear(16, 4))
        >>> x, target = torch.rand(64, 6) * 0.2, torch.randint(4, (64,))
        >>> q = lambda z, index: net(z)
        >>> first = DynamicJSMA(thetas=(0.1, 0.5, 0.9))(x, target, q)
        >>> cheapest = DynamicJSMA(thetas=(0.1, 0.5, 0.9), keep="cheapest")(x, target, q)
        >>> torch.equal(first.success, cheapest.success), bool((cheapest.l1 <= first.l1 + 1e-6).all())
        (True, True)
    """

    KEEP = ("first", "cheapest")

    name = "djsma"
    options = {"thetas": (0.1, 0.3, 0.5, 0.7, 0.9), "keep": "first", "max_iter": 20, "compile": False,
               "on_failure": "keep"}

    def __init__(self, thetas: Sequence[float] = options["thetas"], max_iter: int = options["max_iter"],
                 keep: str = options["keep"], wave: int | None = None, **kwargs):
        thetas = [float(t) for t in thetas]
        if not thetas:
            raise ValueError("thetas must hold at least one step size, e.g. thetas=[0.1, 0.5, 0.9]")
        if any(t <= 0 for t in thetas):
            raise ValueError(f"every theta must be > 0, got {thetas}")
        if sorted(thetas) != thetas:
            raise ValueError(f"thetas must increase, got {thetas}")
        if keep not in self.KEEP:
            raise ValueError(f"keep must be one of {list(self.KEEP)}, got {keep!r}")
        if wave is not None and (isinstance(wave, bool) or not isinstance(wave, int) or wave < 1):
            raise ValueError(f"wave (thetas attempted at once) must be None (chosen by the batch size) or an integer >= 1, got {wave!r}")
        super().__init__(theta=thetas[0], max_iter=max_iter, **kwargs)
        self.thetas = thetas
        self.keep = keep
        self.wave = wave

    #: ``wave=None``: as many thetas at once as keep a batch within this many rows (measured on a CPU:
    #: all 8 at once 2-10x faster below a few hundred inputs, where per-iteration overhead dominates; at
    #: 4096 inputs one at a time is 1.1-1.4x faster, the work, not the iterations, dominating)
    AUTO_WAVE_ROWS = 2048

    def _attempts(self, x0, target, q_fn, thetas, action_mask=None, cancel: bool = False):
        """The attempts of ``thetas`` from the clean input, as one batch of ``len(thetas) * N`` rows:
        ``(x [T, N, D], won [T, N], iterations [T, N])``. With ``cancel``, an input's attempts with a larger
        theta than one that succeeded stop (``keep="first"`` never uses them)."""
        N, T = x0.shape[0], len(thetas)
        sample = torch.arange(N, device=x0.device).repeat(T)  # theta-major: row t * N + s
        theta = torch.tensor(thetas, dtype=x0.dtype, device=x0.device).repeat_interleave(N)
        xa, won, it = self.attempt(x0.repeat(T, 1), target.repeat(T), reindex(q_fn, sample), theta,
                                   None if action_mask is None else action_mask.repeat(T, 1),
                                   sample=sample if cancel else None)
        return xa.view(T, N, -1), won.view(T, N), it.view(T, N)

    def _waves(self, n: int, q_fn) -> list[list[float]]:
        """``thetas`` cut into the groups attempted at once, for ``n`` inputs. A query-only victim gets one
        theta at a time: its per-step query budget and its reuse of estimates (the clean input's for every
        retry) count the attempts one after the other."""
        if gradient_free(q_fn):
            wave = 1
        else:
            wave = max(1, self.AUTO_WAVE_ROWS // max(n, 1)) if self.wave is None else self.wave
        return [self.thetas[k:k + wave] for k in range(0, len(self.thetas), wave)]

    def forward(self, x, target, q_fn, action_mask=None):
        # The attempts are independent (each from the clean input), so ``wave`` of them run as one batch: the
        # same outcome as one after the other, with several times fewer (larger) iterations, which is what
        # costs at the grid's batch sizes (a d-JSMA cell measured 4x faster with all 8 thetas at once).
        if self.keep == "cheapest":
            return self._cheapest(x, target, q_fn, action_mask)
        x0 = x.detach()
        N = x0.shape[0]
        x_adv = x0.clone()
        success = torch.zeros(N, dtype=torch.bool, device=x0.device)
        iterations = torch.zeros(N, dtype=torch.long, device=x0.device)
        todo = torch.arange(N, device=x0.device)
        for thetas in self._waves(N, q_fn):
            if todo.numel() == 0:
                break
            xa, won, it = self._attempts(x0[todo], target[todo], reindex(q_fn, todo), thetas,
                                         None if action_mask is None else action_mask[todo], cancel=True)
            T, rows = len(thetas), torch.arange(todo.numel(), device=x0.device)
            reached = won.any(0)
            first = torch.where(reached, won.to(torch.uint8).argmax(0), T - 1)  # argmax: the first maximum
            went_through = torch.arange(T, device=x0.device)[:, None] <= first[None]
            x_adv[todo] = xa[first, rows]
            success[todo] = reached
            iterations[todo] += (it * went_through).sum(0)
            todo = todo[~reached]
        return self._result(x_adv, x0, success, iterations)

    def _cheapest(self, x, target, q_fn, action_mask=None):
        x0 = x.detach()
        N = x0.shape[0]
        x_adv = x0.clone()
        success = torch.zeros(N, dtype=torch.bool, device=x0.device)
        best_l1 = torch.full((N,), torch.inf, dtype=x0.dtype, device=x0.device)
        iterations = torch.zeros(N, dtype=torch.long, device=x0.device)
        todo = torch.arange(N, device=x0.device)
        for thetas in self._waves(N, q_fn):
            if todo.numel() == 0:
                break
            xs, wons, its = self._attempts(x0[todo], target[todo], reindex(q_fn, todo), thetas,
                                           None if action_mask is None else action_mask[todo])
            for xa, won, it in zip(xs, wons, its):  # in theta order, as one attempt after the other
                iterations[todo] += it
                l1 = (xa - x0[todo]).abs().sum(-1)
                better = won & (l1 < best_l1[todo])  # strictly: a tie keeps the lower theta
                take = better | ~success[todo]  # no success yet: the latest attempt
                x_adv[todo[take]] = xa[take]
                best_l1[todo[better]] = l1[better]
                success[todo] |= won
            # the clean input already wins (L1 0): no other theta can be cheaper
            todo = todo[best_l1[todo] > 0]
        return self._result(x_adv, x0, success, iterations)
