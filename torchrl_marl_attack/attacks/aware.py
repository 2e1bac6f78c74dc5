"""The detector-aware attacker: a target policy that knows the defended team's detector.

It is an attack (step 1, the target), so it lives with the attacks; the detector it reads is any module with the
:class:`~torchrl_marl_attack.defences.BehaviourDetector` interface (``log_probs``, ``threshold``, ``window`` and its
carried window), passed in by the caller, so that :mod:`torchrl_marl_attack.attacks` never imports the defences.
"""

from __future__ import annotations

import math

import torch

from torchrl_marl_attack.attacks.targets import TargetPolicy

__all__ = ["DetectorAwareTarget"]


class DetectorAwareTarget(TargetPolicy):
    """An attacker who knows the detector: the wrapped target, restricted to actions it would not flag.

    Each step, the victim's actions are *plausible* when their surprisal under the detector's
    prediction fits the attacker's allowance; the victim's own greedy action is always kept. If
    the wrapped target's action is plausible it stands; otherwise the plausible action with the
    victim's lowest Q-value (Local Worst among them).

    The allowance: with ``kappa`` None (default, the strongest), the attacker reads the
    detector's window and spends exactly what keeps the window's mean under the threshold:
    ``window * threshold * (1 - margin)`` minus the surprisal of the window's other steps, so a
    few very surprising actions may pass between unsurprising ones; with a number, a fixed cap
    per step. Either way a victim that takes the chosen action is never flagged; what such an
    attack still costs the team is the figure.

    Args:
        inner: the target policy it restricts (its victim is attacked).
        detector: the :class:`BehaviourDetector` of the defended team (its state is read, not changed).
        kappa: a fixed surprisal cap per step (None: the window budget).
        margin: the share of the window budget left unspent (rounding, and the other agents' moves).
    """

    def __init__(self, inner: TargetPolicy, detector, kappa: float | None = None,
                 margin: float = 0.02):
        super().__init__(inner.victim)
        if not math.isfinite(detector.threshold):
            raise ValueError("DetectorAwareTarget needs a calibrated detector (a finite threshold)")
        self.inner, self.detector, self.margin = inner, detector, float(margin)
        self.kappa = None if kappa is None else float(kappa)
        self.in_keys = list(dict.fromkeys([*inner.in_keys, *detector.in_keys, ("agents", "action_value")]))

    def allowance(self, tensordict) -> torch.Tensor:
        """The most surprisal the victim's action may have at this step, [B]."""
        if self.kappa is not None:
            return torch.full((tensordict.batch_size[0],), self.kappa, device=tensordict.device)
        _, _, window = self.detector._carried(tensordict)
        budget = self.detector.window * self.detector.threshold * (1 - self.margin)
        return budget - window[:, self.victim, 1:].sum(-1)

    def choose(self, tensordict, mask):
        target = self.inner(tensordict).get(("attack", "target_action"))
        logp = self.detector.log_probs(tensordict)[:, self.victim]  # [B, n]
        own = tensordict.get(("agents", "action"))[:, self.victim]
        plausible = mask & (-logp <= self.allowance(tensordict)[:, None])
        plausible[torch.arange(len(own)), own] = True
        q = tensordict.get(("agents", "action_value"))[:, self.victim]
        fallback = q.masked_fill(~plausible, torch.inf).argmin(-1)
        keep = plausible.gather(-1, target.unsqueeze(-1)).squeeze(-1)
        return torch.where(keep, target, fallback)
