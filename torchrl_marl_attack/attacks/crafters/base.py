"""What every crafter shares: its result (:class:`CraftResult`), its base class (:class:`Crafter`: feature mask,
bounds, budgets) and the registry that names it (:func:`register_crafter`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchrl_marl_attack.attacks.crafters.jacobians import QFunction
from torchrl_marl_attack.attacks.crafters.pairs import _project
from torchrl_marl_attack.registry import Registry

__all__ = ["CraftResult", "Crafter", "CRAFTER_REGISTRY", "register_crafter"]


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


#: The crafters by name (:func:`register_crafter`): each class declares its ``name`` and its ``options`` with their
#: defaults, the one source of both for :func:`~torchrl_marl_attack.attacks.make_crafter`, ``AttackSpec`` and the docs.
CRAFTER_REGISTRY = Registry("crafter")


def register_crafter(cls=None, *, overwrite: bool = False):
    """Registers a :class:`Crafter` subclass under its ``name`` with its ``options`` (name -> default; the budgets
    ``max_l0`` / ``max_l1`` / ``max_linf`` and ``continuous_only`` every crafter takes are not listed). Use as a
    decorator; then ``AttackSpec(crafter=<name>)``, grids and the recipes take it.

        >>> from torchrl_marl_attack.attacks.crafters import legal_argmax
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
        return CRAFTER_REGISTRY.register_class(c, Crafter, "register_crafter", overwrite=overwrite)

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
