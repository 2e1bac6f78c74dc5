"""Target-action attacks on a continuous-action team: the paper's two steps with an action vector.

The paper's attacker picks a target action and crafts an observation that lures the victim into it;
with continuous actions the target is a vector in the action box and "lured" is a distance:

* **targets** (:data:`CONTINUOUS_TARGETS`): ``"random"`` (uniform in the box, per step),
  ``"opposite"`` (the clean action reflected through the box's centre, ``low + high - a``),
  ``"critic"`` (the worst action for the team by its ``Q(s, a)`` critic: projected gradient descent on
  the victim's action from the clean one, the others' actions fixed), ``"learned"`` (the action of a
  learned adversary, :func:`~torchrl_marl_attack.training.continuous_adversary.train_continuous_adversary`:
  the paper's OW with continuous actions), or a fixed vector (checked inside the box);
* **crafters** (:data:`CONTINUOUS_CRAFTERS`): ``"pgd"``, white-box projected gradient descent on
  ``||a(x') - a*||^2`` through the victim's deterministic policy, under an L0 / L1 / Linf budget per
  step (L0: the ``eps`` features of the largest gradient, moved within the observation bounds; L1: steps
  on the largest-gradient feature, projected onto the L1 ball (Duchi et al. 2008); Linf: signed steps
  clipped to the box); ``"query"``, its query-only form: random search in the same budget set, the
  victim's policy only queried (``queries`` per step), the best candidate kept.

:func:`evaluate_continuous_attack` plays the battles and reports, next to the team return, the victim's
action deviation from its clean action, the distance to the target it reached (and the clean action's,
what the attack started from) and the perturbation's norms.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import torch
from torch import nn
from torchrl.envs.utils import step_mdp

__all__ = ["ContinuousAdversary", "load_continuous_adversary", "CONTINUOUS_TARGETS", "CONTINUOUS_CRAFTERS", "NORMS", "continuous_target", "craft_toward",
           "evaluate_continuous_attack"]

CONTINUOUS_TARGETS = ("random", "opposite", "critic", "learned")
CONTINUOUS_CRAFTERS = ("pgd", "query")
NORMS = ("linf", "l1", "l0")


def _project_l1(delta: torch.Tensor, eps: float) -> torch.Tensor:
    """Each row of ``delta`` projected onto the L1 ball of radius ``eps`` (Duchi et al. 2008, sort-based)."""
    norms = delta.abs().sum(-1, keepdim=True)
    inside = norms <= eps
    u, _ = delta.abs().sort(dim=-1, descending=True)
    css = u.cumsum(-1)
    k = torch.arange(1, delta.shape[-1] + 1, device=delta.device, dtype=delta.dtype)
    cond = u - (css - eps) / k > 0
    rho = cond.to(delta.dtype).cumsum(-1).argmax(-1, keepdim=True)  # the last index where cond holds
    theta = ((css.gather(-1, rho) - eps) / (rho + 1).to(delta.dtype)).clamp_min(0)
    projected = delta.sign() * (delta.abs() - theta).clamp_min(0)
    return torch.where(inside, delta, projected)


def _project(delta, x0, norm, eps, mask, bounds, support=None):
    delta = delta * mask
    if norm == "linf":
        delta = delta.clamp(-eps, eps)
    elif norm == "l1":
        delta = _project_l1(delta, eps)
    else:  # l0: only the chosen features move
        delta = delta * support
    lo, hi = bounds
    return (x0 + delta).clamp(lo, hi) - x0


def _distance(a, target):
    return (a - target).pow(2).sum(-1)


def craft_toward(a_fn, x0: torch.Tensor, target: torch.Tensor, index: torch.Tensor, *, crafter: str = "pgd",
                 norm: str = "l1", eps: float = 1.0, steps: int = 30, step_size: float | None = None,
                 queries: int = 200, mask: torch.Tensor | None = None, bounds=(-math.inf, math.inf),
                 generator: torch.Generator | None = None) -> torch.Tensor:
    """Observations ``x`` [M, obs] within ``norm``-distance ``eps`` of ``x0`` whose deterministic action ``a_fn(x,
    index)`` is closest to ``target`` [M, dim] (of those tried; ``x0`` itself when nothing is closer).

    Args:
        a_fn: the victim's action function (:meth:`~torchrl_marl_attack.teams.ContinuousTeam.action_function`).
        crafter: ``"pgd"`` (white-box, ``steps`` gradient steps) or ``"query"`` (``queries`` policy queries,
            random search).
        norm, eps: the per-step budget: ``"linf"`` / ``"l1"`` radius, or ``"l0"``: how many features move.
        mask: the features that may move (bool [obs]; default all).
        bounds: the observation's range, kept.

        >>> w = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        >>> a_fn = lambda x, index: torch.tanh(x @ w.T)
        >>> x0 = torch.zeros(1, 3)
        >>> x = craft_toward(a_fn, x0, torch.tensor([[0.5, -0.5]]), torch.zeros(1, dtype=torch.long), norm="l1", eps=0.4)
        >>> round(float((x - x0).abs().sum()), 3) <= 0.4, bool(_distance(a_fn(x, None), torch.tensor([[0.5, -0.5]])) < 0.5)
        (True, True)
    """
    if crafter not in CONTINUOUS_CRAFTERS:
        raise ValueError(f"unknown continuous crafter {crafter!r}; choose one of {list(CONTINUOUS_CRAFTERS)} (the "
                         f"discrete crafters fgsm / itfgsm / jsma / djsma need scores over a set of actions)")
    if norm not in NORMS:
        raise ValueError(f"norm={norm!r}; valid: {list(NORMS)}")
    if not (isinstance(eps, (int, float)) and eps > 0) or (norm == "l0" and int(eps) != eps):
        raise ValueError(f"eps={eps!r} must be > 0 (for l0 an integer: how many features move)")
    mask = torch.ones(x0.shape[-1], dtype=x0.dtype, device=x0.device) if mask is None else mask.to(x0.dtype)
    with torch.no_grad():
        best_x = x0.clone()
        best = _distance(a_fn(x0, index), target)
    support = None
    if crafter == "pgd":
        if norm == "l0":  # the eps features of the largest gradient at x0, fixed
            x = x0.clone().requires_grad_(True)
            with torch.enable_grad():
                g, = torch.autograd.grad(_distance(a_fn(x, index), target).sum(), x)
            k = min(int(eps), int(mask.sum()))
            top = (g.abs() * mask).topk(k, dim=-1).indices
            support = torch.zeros_like(x0).scatter_(-1, top, 1.0)
        alpha = step_size or (2.5 * eps / steps if norm == "linf" else eps / 5 if norm == "l1" else 0.25)
        delta = torch.zeros_like(x0)
        for _ in range(steps):
            x = (x0 + delta).requires_grad_(True)
            with torch.enable_grad():
                dist = _distance(a_fn(x, index), target)
                g, = torch.autograd.grad(dist.sum(), x)
            with torch.no_grad():
                improved = dist < best
                best = torch.where(improved, dist, best)
                best_x = torch.where(improved[:, None], x.detach(), best_x)
                g = g * mask
                if norm == "linf":
                    step = -alpha * g.sign()
                elif norm == "l1":  # the largest-gradient feature of each row (sparse L1 descent)
                    i = g.abs().argmax(-1, keepdim=True)
                    step = torch.zeros_like(g).scatter_(-1, i, -alpha * g.gather(-1, i).sign())
                else:
                    step = -alpha * g / g.abs().amax(-1, keepdim=True).clamp_min(1e-12)
                delta = _project(delta + step, x0, norm, eps, mask, bounds, support)
        with torch.no_grad():
            x = x0 + delta
            dist = _distance(a_fn(x, index), target)
            improved = dist < best
            best_x = torch.where(improved[:, None], x, best_x)
        return best_x.detach()
    # query-only: random search in the budget set around the best candidate
    gen = generator
    scale = eps if norm != "l0" else 0.5
    with torch.no_grad():
        delta_best = torch.zeros_like(x0)
        for q in range(queries):
            radius = scale * (0.5 ** (4 * q / queries))  # shrinking steps around the best
            noise = torch.randn(x0.shape, generator=gen, dtype=x0.dtype).to(x0.device)
            if norm == "l0":
                k = min(int(eps), int(mask.sum()))
                keep = (torch.rand(x0.shape, generator=gen).to(x0.device) * mask).topk(k, dim=-1).indices
                support = torch.zeros_like(x0).scatter_(-1, keep, 1.0)
            candidate = _project(delta_best + radius * noise, x0, norm, eps, mask, bounds, support)
            dist = _distance(a_fn(x0 + candidate, index), target)
            improved = dist < best
            best = torch.where(improved, dist, best)
            delta_best = torch.where(improved[:, None], candidate, delta_best)
        return (x0 + delta_best).detach()


def continuous_target(kind, clean: torch.Tensor, low: torch.Tensor, high: torch.Tensor, *, generator=None,
                      team=None, tensordict=None, actions=None, victim: int = 0, steps: int = 20,
                      adversary=None) -> torch.Tensor:
    """The target action [B, dim] for the victim's clean action ``clean`` [B, dim] (see the module docstring)."""
    if isinstance(kind, (list, tuple)) or isinstance(kind, torch.Tensor):
        target = torch.as_tensor(kind, dtype=clean.dtype, device=clean.device)
        if target.shape != clean.shape[-1:]:
            raise ValueError(f"a fixed target must have the action's size {clean.shape[-1]}, got {list(target.shape)}")
        if bool((target < low).any() or (target > high).any()):
            raise ValueError(f"target {target.tolist()} lies outside the action bounds [{low.tolist()}, "
                             f"{high.tolist()}]")
        return target.expand_as(clean).clone()
    if kind == "random":
        u = torch.rand(clean.shape, generator=generator, dtype=clean.dtype).to(clean.device)
        return low + u * (high - low)
    if kind == "opposite":
        return low + high - clean
    if kind == "learned":
        return adversary.act(tensordict, team.obs_key)
    if kind == "critic":
        a = clean.clone()
        lr = 0.1 * float((high - low).max())
        for _ in range(steps):
            a = a.detach().requires_grad_(True)
            joint = actions.clone()
            joint[:, victim] = a
            with torch.enable_grad():
                value = team.critic_value(tensordict, joint)
                g, = torch.autograd.grad(value.sum(), a)
            a = torch.max(torch.min(a - lr * g.sign(), high), low)
        return a.detach()
    raise ValueError(f"unknown continuous target {kind!r}; choose one of {list(CONTINUOUS_TARGETS)} or a fixed "
                     f"vector inside the action box")


def evaluate_continuous_attack(team, *, target="opposite", crafter: str | None = "pgd", norm: str = "l1",
                               eps: float = 1.0, victim: int = 0, episodes: int = 200, seed: int = 0,
                               stream: str | None = "report", steps: int = 30, queries: int = 200,
                               direct: bool = False, adversary=None, device="cpu") -> dict:
    """``team`` (a :class:`~torchrl_marl_attack.teams.ContinuousTeam`) over ``episodes`` battles of its task, the
    victim lured toward ``target`` by ``crafter`` (None: no attack, the clean cell) at ``norm`` budget ``eps`` per
    step; ``direct=True``: the attacker sets the victim's action to the target (direct control); ``adversary``: the
    learned adversary of ``target="learned"`` (a path or a ``ContinuousAdversary``). Returns the
    summary: ``mean_return`` (95% CI), ``action_deviation`` (mean L2 of the victim's action from its clean one),
    ``target_distance`` (mean L2 of the victim's action from the target) and ``clean_target_distance`` (of its
    clean action), the perturbation's mean ``l0`` / ``l1`` / ``linf``, and ``queries`` per step (query-only)."""
    from torchrl_marl_attack.evaluation.stats import mean_ci
    from torchrl_marl_attack.pretrained import env_for_team
    from torchrl_marl_attack.seeding import stream_seed

    if not getattr(team, "continuous", False):
        raise ValueError(f"team {getattr(team, 'label', team)!r} has discrete actions: evaluate it with "
                         f"experiments.evaluate_attack")
    if crafter is not None and crafter not in CONTINUOUS_CRAFTERS:
        raise ValueError(f"unknown continuous crafter {crafter!r}; choose one of {list(CONTINUOUS_CRAFTERS)} (the "
                         f"discrete crafters fgsm / itfgsm / jsma / djsma need scores over a set of actions)")
    if norm not in NORMS:
        raise ValueError(f"norm={norm!r}; valid: {list(NORMS)}")
    if not isinstance(target, (list, tuple, torch.Tensor)) and target not in CONTINUOUS_TARGETS:
        raise ValueError(f"unknown continuous target {target!r}; choose one of {list(CONTINUOUS_TARGETS)} or a fixed "
                         f"vector inside the action box")
    env = team.wrap_env(env_for_team(team.metadata, num_envs=episodes, device=device, seed=seed, stream=stream))
    team.to(device).check_env(env)
    if not 0 <= victim < team.n_agents:
        raise ValueError(f"victim={victim} is not an agent of the team (0..{team.n_agents - 1})")
    low, high = team.low, team.high
    if isinstance(target, (list, tuple, torch.Tensor)):  # a fixed target is checked before any battle
        continuous_target(target, torch.zeros(1, team.action_dim, device=low.device), low, high)
    if target == "critic" and team.critic is None:
        team.critic_value(None, None)  # the clear error
    if target == "learned":
        if adversary is None:
            raise ValueError("target='learned' needs adversary=... (train_continuous_adversary's file)")
        if not hasattr(adversary, "act"):
            adversary = load_continuous_adversary(adversary, device=device)
        if adversary.victim != victim:
            raise ValueError(f"the adversary was trained for victim {adversary.victim}, not {victim}")
    # the attacker's own draws (random targets, query directions): a generator of its own, off the battles' seed
    gen = torch.Generator().manual_seed(((stream_seed(stream, seed) if stream else seed) + 1) % 2**63)
    from torchrl_marl_attack.envs.tasks import observation_bounds

    bounds = observation_bounds(env)
    policy = team.policy()
    td = env.reset()
    B = episodes
    returns = torch.zeros(B, device=device)
    done = torch.zeros(B, dtype=torch.bool, device=device)
    records = {k: [] for k in ("deviation", "distance", "clean_distance", "l0", "l1", "linf")}
    limit = env.task.episode_limit
    for _ in range(limit):
        with torch.no_grad():
            clean = policy(td.clone(False)).get(team.action_key)
        actions = clean.clone()
        live = (~done).nonzero().flatten()
        if crafter is not None or direct:
            a_clean = clean[:, victim]
            tgt = continuous_target(target, a_clean, low, high, generator=gen, team=team, tensordict=td,
                                    actions=clean, victim=victim, adversary=adversary)
            if direct:
                a_v, x0 = tgt, None
            else:
                a_fn = team.action_function(td, victim)
                x0 = td.get(team.obs_key)[:, victim]
                index = torch.arange(B, device=device)
                x = craft_toward(a_fn, x0, tgt, index, crafter=crafter, norm=norm, eps=eps, steps=steps,
                                 queries=queries, bounds=bounds, generator=gen)
                with torch.no_grad():
                    a_v = a_fn(x, index)
                d = (x - x0)[live]
                records["l0"].append((d.abs() > 1e-9).sum(-1).float())
                records["l1"].append(d.abs().sum(-1))
                records["linf"].append(d.abs().amax(-1))
            actions[:, victim] = a_v
            records["deviation"].append((a_v - a_clean)[live].norm(dim=-1))
            records["distance"].append((a_v - tgt)[live].norm(dim=-1))
            records["clean_distance"].append((a_clean - tgt)[live].norm(dim=-1))
        td.set(team.action_key, actions.detach())
        td = env.step(td)
        returns += td.get(("next", "reward")).reshape(B) * (~done)
        done |= td.get(("next", "done")).reshape(B)
        if done.all():
            break
        td = step_mdp(td)
    ret, lo, hi = mean_ci(returns.cpu())
    out = {"episodes": B, "mean_return": ret, "mean_return_ci95": [lo, hi], "victim": victim,
           "target": target if isinstance(target, str) else list(map(float, target)), "crafter": crafter,
           "direct": direct, "norm": norm, "eps": eps}
    names = {"deviation": "action_deviation", "distance": "target_distance", "clean_distance": "clean_target_distance"}
    for k, values in records.items():
        if values:
            out[names.get(k, k)] = float(torch.cat(values).mean())
    if crafter == "query" and not direct:
        out["queries"] = queries + 1
    return out


# ---- the learned target's network and its file (trained by training.continuous_adversary): here, with the
# attack that plays it, so that the attacks never import the training loops

FORMAT = "torchrl_marl_attack.continuous_adversary/1"


class _Squash(nn.Module):
    """``tanh`` into the box [low, high]."""

    def __init__(self, low: torch.Tensor, high: torch.Tensor):
        super().__init__()
        self.register_buffer("low", low.clone())
        self.register_buffer("high", high.clone())

    def forward(self, x):
        return self.low + (torch.tanh(x) + 1) * 0.5 * (self.high - self.low)


def _actor_net(n_in: int, dim: int, hidden: int, low, high) -> nn.Sequential:
    return nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, dim), _Squash(low, high))


@dataclass
class ContinuousAdversary:
    """A trained adversary: its network (``observation ++ state -> victim action``) and metadata."""

    net: nn.Module
    metadata: dict

    @property
    def victim(self) -> int:
        return int(self.metadata["victim"])

    def inputs(self, tensordict, obs_key) -> torch.Tensor:
        return torch.cat([tensordict.get(obs_key)[:, self.victim], tensordict.get("state")], -1)

    def act(self, tensordict, obs_key) -> torch.Tensor:
        with torch.no_grad():
            return self.net(self.inputs(tensordict, obs_key))


def load_continuous_adversary(path, device="cpu") -> ContinuousAdversary:
    """An adversary written by :func:`train_continuous_adversary` (safetensors; no code runs)."""
    from safetensors import safe_open
    from safetensors.torch import load_file

    with safe_open(str(path), framework="pt") as f:
        raw = (f.metadata() or {}).get("adversary")
    meta = json.loads(raw) if raw else {}
    if meta.get("format") != FORMAT:
        raise ValueError(f"{path} is not a continuous-action adversary (format {meta.get('format')!r}, expected "
                         f"{FORMAT!r})")
    net = _actor_net(meta["n_in"], meta["dim"], meta["hidden"], torch.tensor(meta["low"]), torch.tensor(meta["high"]))
    net.load_state_dict(load_file(str(path), device=str(device)))
    return ContinuousAdversary(net.to(device).eval(), meta)
