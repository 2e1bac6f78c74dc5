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

Layout (one job per module): :mod:`.jacobians` (the victim's Jacobian and the shared helpers), :mod:`.pairs`
(JSMA's pair search and move, compiled or not), :mod:`.base` (:class:`Crafter`, :class:`CraftResult`, the
registry), one module per crafter family (:mod:`.fgsm`, :mod:`.jsma`). A crafter of one's own is one file and its
registration (:func:`register_crafter`).
"""

from __future__ import annotations

from torchrl_marl_attack.attacks.crafters.base import CRAFTER_REGISTRY, CraftResult, Crafter, register_crafter
from torchrl_marl_attack.attacks.crafters.fgsm import FGSM, ItFGSM
from torchrl_marl_attack.attacks.crafters.jacobians import (QFunction, compiled_sequential_jacobian, gradient_free,
                                                            has_sequential_jacobian, jacobian, legal_argmax, reindex,
                                                            sequential_jacobian)
from torchrl_marl_attack.attacks.crafters.jsma import DynamicJSMA, JSMA
from torchrl_marl_attack.attacks.crafters.pairs import best_pair, pair_saliency

__all__ = ["CraftResult", "Crafter", "FGSM", "ItFGSM", "JSMA", "DynamicJSMA", "jacobian", "pair_saliency", "best_pair",
           "legal_argmax", "reindex", "gradient_free", "sequential_jacobian", "has_sequential_jacobian",
           "compiled_sequential_jacobian", "CRAFTER_REGISTRY", "register_crafter", "QFunction"]
