"""FGSM (the paper's untargeted baseline) and it-FGSM (targeted, iterative, within an Linf ball)."""

from __future__ import annotations

import torch

from torchrl_marl_attack.attacks.crafters.base import Crafter, register_crafter
from torchrl_marl_attack.attacks.crafters.jacobians import gradient_free, jacobian, legal_argmax

__all__ = ["FGSM", "ItFGSM"]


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
