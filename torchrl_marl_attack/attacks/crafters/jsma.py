"""JSMA (the paper's pairwise, bidirectional saliency map) and d-JSMA (JSMA retried with increasing theta)."""

from __future__ import annotations

from typing import Sequence

import torch

from torchrl_marl_attack.attacks.crafters.base import Crafter, register_crafter
from torchrl_marl_attack.attacks.crafters.jacobians import QFunction, gradient_free, jacobian, legal_argmax, reindex
from torchrl_marl_attack.attacks.crafters.pairs import _jsma_move

__all__ = ["JSMA", "DynamicJSMA"]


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
