"""What the attacker may read of the victim's network: the threat model of step 2.

The crafters (:mod:`~torchrl_marl_attack.attacks.crafters`) see the victim through one
protocol, ``q_fn(x, index) -> Q`` with an optional ``q_fn.jacobian(x, index, weights)``;
this module decides what sits behind it:

* ``white_box`` (the paper's): the victim's own network, with its analytic Jacobian;
* ``queries``: the victim's Q-values on inputs of the attacker's choice, never its
  gradient. :class:`QueryOracle` answers the queries (detached, so autograd cannot reach the
  network), counts them per battle and per attacked step, and estimates the Jacobian's rows
  by finite differences: coordinate-wise (``estimator="zoo"``, Chen et al. 2017's ZOO, every
  allowed feature or ``coordinates`` random ones per estimate) or along random directions
  (``estimator="spsa"``, Rademacher directions as in SPSA / NES), all probes of a batch in
  one call of the network (no loop over samples or directions). A query budget per attacked
  step (``max_queries``) is never exceeded: an estimate that would pass it is not made (the
  crafter then has no direction and stops);
* ``transfer``: the crafter works on a surrogate team's network (a replica trained by the
  same recipe with another seed, :class:`SurrogateTracker` keeps its recurrent state on what
  the victim saw) and the result is sent to the real victim; ``crafted`` then says whether
  the surrogate took the target, ``success`` whether the victim did.

Why our own: ART has ZOO and HopSkipJump for image classifiers, one sample at a time and
without a recurrent victim or a per-step budget; the crafters here need batched estimates of
two weighted Jacobian rows (JSMA's alpha and beta) for a GRU victim in a running battle.

    >>> import torch
    >>> net = torch.nn.Linear(4, 3)
    >>> oracle = QueryOracle(lambda x, index: net(x), n=2, estimator="zoo", difference="central")
    >>> q, jac = oracle.jacobian(torch.zeros(2, 4), torch.arange(2))
    >>> torch.allclose(jac, net.weight.expand(2, 3, 4), atol=1e-3), oracle.queries.tolist()
    (True, [9, 9])
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_marl_attack.registry import Registry, RegistryNames, RegistryOptions

__all__ = ["ACCESS", "ACCESS_OPTIONS", "ACCESS_REGISTRY", "AccessMode", "AccessBinding", "register_access",
           "access_mode", "QueryOracle", "QueryAccess", "SurrogateTracker", "check_access_options", "load_surrogate",
           "SURROGATE_HIDDEN_KEY"]

#: The access modes by name (:func:`register_access`): each :class:`AccessMode` subclass declares its ``name`` and
#: its ``options`` with their defaults, the one source of both for ``AttackSpec``, the builder and the docs.
ACCESS_REGISTRY = Registry("access")

#: The attacker's access to the victim's network (see the module docstring), live: a mode registered later is in it.
ACCESS = RegistryNames(ACCESS_REGISTRY)

#: The options of each access, with their defaults (``transfer`` needs ``surrogate``: a team
#: checkpoint path or ``pretrained:NAME``), read from the registered classes.
ACCESS_OPTIONS = RegistryOptions(ACCESS_REGISTRY)

ESTIMATORS = ("zoo", "spsa")
DIFFERENCES = ("central", "forward")

SURROGATE_HIDDEN_KEY = ("attack", "surrogate_rnn_hidden")


def _positive_int_or_none(name, value):
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"access option {name} must be an integer >= 1 (or null), got {value!r}")
    return value


def check_access_options(access: str, options: Mapping | None) -> dict:
    """``options`` of ``access`` over the defaults of :data:`ACCESS_OPTIONS`, every value checked
    (by the mode's :meth:`AccessMode.check_options`).

    An option given as None takes its default; an option ``access`` does not take is refused,
    naming the ones it takes.

        >>> check_access_options("queries", {"estimator": "zoo"})["estimator"]
        'zoo'
        >>> check_access_options("queries", {"max_queries": 0})
        Traceback (most recent call last):
        ...
        ValueError: access option max_queries must be an integer >= 1 (or null), got 0
        >>> check_access_options("white_box", {"directions": 4})
        Traceback (most recent call last):
        ...
        ValueError: access option 'directions' does not apply to access 'white_box' (an option of ['queries']); it takes []
    """
    if access not in ACCESS_REGISTRY:
        raise ValueError(f"unknown access {access!r}; choose one of {list(ACCESS)}")
    options = dict(options or {})
    takes = ACCESS_OPTIONS[access]
    for key, value in options.items():
        if key not in takes and value is not None:
            users = [a for a in ACCESS if key in ACCESS_OPTIONS[a]]
            hint = f" (an option of {users})" if users else ""
            raise ValueError(f"access option {key!r} does not apply to access {access!r}{hint}; "
                             f"it takes {sorted(takes)}")
    out = {**takes, **{k: v for k, v in options.items() if v is not None}}
    ACCESS_REGISTRY.get(access).check_options(out, given=options)
    return out


class QueryOracle:
    """The victim's Q-values as a query-only oracle: answers counted, gradients estimated.

    One oracle serves one attacked step of ``n`` battles (:class:`QueryAccess` makes a fresh
    one each step): ``queries`` [n] counts the network evaluations asked for each battle.
    An answer the attacker already has costs nothing: the first input queried for a battle
    (its clean observation, which d-JSMA returns to for every theta) and the last one.

    Args:
        q_fn: the victim's ``q_fn(x, index)`` (the crafters' protocol); only its values are used.
        n: the battles of the step (``index`` lies in ``0..n-1``).
        estimator: ``"zoo"`` (coordinate-wise) or ``"spsa"`` (random +-1 directions).
        directions: SPSA's directions per estimate.
        coordinates: ZOO's coordinates per estimate, drawn at random among the allowed
            features (None: every allowed feature).
        difference: ``"forward"`` (``f(x + h u) - f(x)``, one query per probe, the center
            reused) or ``"central"`` (``f(x + h u) - f(x - h u)``, two).
        fd_step: the probe size ``h``. Probes may leave the observation's range by ``h``:
            the attacker queries the network, not the env.
        max_queries: the most queries per battle and step (None: no budget).
        reuse: how many consecutive gradient requests of a battle one estimate serves (1: a
            fresh estimate each time; the victim's values are still queried at every point).
        feature_mask: [D] bool, the features the crafter may change (the others are not probed).
        seed: seed of the probes' generator.
    """

    gradient_free = True  # the crafters use jacobian() instead of autograd

    def __init__(self, q_fn: Callable, n: int, estimator: str = "spsa", directions: int = 8,
                 coordinates: int | None = None, difference: str = "forward", fd_step: float = 0.01,
                 max_queries: int | None = None, reuse: int = 1, feature_mask: torch.Tensor | None = None,
                 generator: torch.Generator | None = None, seed: int = 0):
        self.q_fn, self.n = q_fn, int(n)
        self.estimator, self.directions, self.coordinates = estimator, int(directions), coordinates
        self.difference, self.h, self.max_queries = difference, float(fd_step), max_queries
        self.feature_mask = feature_mask
        self.generator = generator
        self.seed = seed
        self.reuse = int(reuse)
        self.queries = None  # [n] long, made at the first query (its device)
        self._have = None  # per battle: whether its first (clean) input was asked; see _remember_init
        self._jac = None  # the latest estimate per battle [n, A, D], its uses, and the one at the clean input

    def _count(self, index: torch.Tensor, k: int | torch.Tensor) -> None:
        if self.queries is None:
            self.queries = torch.zeros(self.n, dtype=torch.long, device=index.device)
        add = torch.as_tensor(k, dtype=torch.long, device=index.device).expand(index.shape)
        self.queries.index_add_(0, index, add)

    def _generator(self, device) -> torch.Generator:
        if self.generator is None or self.generator.device != torch.device(device):
            self.generator = torch.Generator(device=device)
            self.generator.manual_seed(self.seed)
        return self.generator

    # --------------------------------------------------------------- values
    def _remember_init(self, x: torch.Tensor, q: torch.Tensor) -> None:
        """Per battle: the first input asked (its clean one) and the last, with their answers."""
        self._first_x = torch.zeros(self.n, x.shape[1], dtype=x.dtype, device=x.device)
        self._first_q = torch.zeros(self.n, q.shape[1], dtype=q.dtype, device=q.device)
        self._last_x, self._last_q = self._first_x.clone(), self._first_q.clone()
        self._have = torch.zeros(self.n, dtype=torch.bool, device=x.device)

    @torch.no_grad()
    def __call__(self, x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        """The victim's Q-values for ``x`` [M, D] in battles ``index`` [M] (detached)."""
        x = x.detach()
        if self._have is None:
            q = self.q_fn(x, index).detach()
            self._count(index, 1)
            self._remember_init(x, q)
            miss = torch.ones(x.shape[0], dtype=torch.bool, device=x.device)
        else:
            known = self._have[index]
            is_first = known & (x == self._first_x[index]).all(-1)
            is_last = known & (x == self._last_x[index]).all(-1) & ~is_first
            q = torch.where(is_first[:, None], self._first_q[index], self._last_q[index])
            miss = ~(is_first | is_last)
            if miss.any():  # only what the attacker does not know yet is asked (and counted)
                rows = miss.nonzero().squeeze(1)
                q[rows] = self.q_fn(x[rows], index[rows]).detach()
                self._count(index[rows], 1)
        new = miss & ~self._have[index]
        self._first_x[index[new]], self._first_q[index[new]], self._have[index[new]] = x[new], q[new], True
        self._last_x[index], self._last_q[index] = x, q
        return q

    # --------------------------------------------------------------- gradients
    def _cost(self, D: int) -> int:
        per_probe = 2 if self.difference == "central" else 1
        if self.estimator == "spsa":
            return per_probe * self.directions
        return per_probe * (D if self.coordinates is None else min(self.coordinates, D))

    def _estimate(self, x: torch.Tensor, index: torch.Tensor, q: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
        """Finite-difference estimate of the full Jacobian dQ/dx [m, A, D] at ``x`` [m, D] (queries counted)."""
        m, D = x.shape
        A, h = q.shape[1], self.h
        gen = self._generator(x.device)
        if self.estimator == "spsa":
            u = torch.randint(0, 2, (m, self.directions, D), generator=gen, device=x.device).to(x.dtype) * 2 - 1
            u = u * allowed.to(x.dtype)
        else:
            features = allowed.nonzero().squeeze(1)
            n_allowed = features.numel()
            if self.coordinates is not None and self.coordinates < n_allowed:
                pick = torch.rand(m, n_allowed, generator=gen, device=x.device).argsort(-1)[:, :self.coordinates]
                features = features[pick]  # [m, k]
            else:
                features = features.expand(m, n_allowed)
            u = torch.zeros(m, features.shape[1], D, dtype=x.dtype, device=x.device)
            u.scatter_(2, features[:, :, None], 1.0)
        P = u.shape[1]
        probes = [x[:, None] + h * u] + ([x[:, None] - h * u] if self.difference == "central" else [])
        flat = torch.cat(probes, dim=1).reshape(-1, D)
        qp = self.q_fn(flat, index.repeat_interleave(flat.shape[0] // m)).detach().reshape(m, -1, A)
        self._count(index, qp.shape[1])
        df = (qp[:, :P] - qp[:, P:]) / (2 * h) if self.difference == "central" else (qp - q[:, None]) / h  # [m, P, A]
        jac = torch.einsum("mpa,mpd->mad", df, u)  # ZOO: one coordinate per probe
        return jac / P if self.estimator == "spsa" else jac  # SPSA: E[u u^T] = I on the allowed features

    @torch.no_grad()
    def jacobian(self, x: torch.Tensor, index: torch.Tensor, weights: torch.Tensor | None = None):
        """``(Q, weights @ dQ/dx)`` as :func:`~torchrl_marl_attack.attacks.crafters.jacobian`, estimated.

        An estimate serves ``reuse`` consecutive requests of its battle (a JSMA step moves two
        features: the local slope changes little); the estimate at the battle's clean input is
        kept for every retry from it (d-JSMA's next theta). Rows whose battle has no budget
        left for an estimate (and the check that follows it) get a zero gradient.
        """
        x = x.detach()
        q = self(x, index)
        M, D = x.shape
        A = q.shape[1]
        w = torch.eye(A, dtype=x.dtype, device=x.device).expand(M, A, A) if weights is None else weights
        if self._jac is None:
            self._jac = torch.zeros(self.n, A, D, dtype=x.dtype, device=x.device)
            self._jac0 = torch.zeros_like(self._jac)
            self._age = torch.full((self.n,), self.reuse, dtype=torch.long, device=x.device)  # no estimate yet
            self._have0 = torch.zeros(self.n, dtype=torch.bool, device=x.device)
        full = torch.zeros(M, A, D, dtype=x.dtype, device=x.device)
        allowed = (self.feature_mask.to(x.device) if self.feature_mask is not None
                   else torch.ones(D, dtype=torch.bool, device=x.device))
        if M == 0 or not allowed.any():
            return q, w @ full
        at_clean = (x == self._first_x[index]).all(-1)
        use0 = at_clean & self._have0[index]
        use_cache = ~use0 & (self._age[index] < self.reuse)
        fresh = ~(use0 | use_cache)
        if self.max_queries is not None:  # every direction given must leave a query for the check after the step
            left = self.max_queries - self.queries[index]
            use0 &= left >= 1
            use_cache &= left >= 1
            fresh &= left >= self._cost(int(allowed.sum())) + 1
        rows = fresh.nonzero().squeeze(1)
        if rows.numel():
            jac = self._estimate(x[rows], index[rows], q[rows], allowed)
            full[rows] = jac
            self._jac[index[rows]], self._age[index[rows]] = jac, 0
            clean = rows[at_clean[rows]]
            self._jac0[index[clean]], self._have0[index[clean]] = full[clean], True
        full[use0] = self._jac0[index[use0]]
        full[use_cache] = self._jac[index[use_cache]]
        self._age[index[use_cache | fresh]] += 1
        return q, w @ full


class QueryAccess:
    """``victim_q`` for a query-only attacker: each step, a fresh :class:`QueryOracle` per battle batch.

    Args:
        victim_q: the white-box factory ``victim_q(tensordict) -> q_fn`` it hides.
        feature_mask: the crafter's feature mask (features it may not change are not probed).
        **options: :data:`ACCESS_OPTIONS` ``["queries"]`` (checked).
    """

    counts_queries = True  # ObservationAttack records ("attack", "queries")

    def __init__(self, victim_q: Callable, feature_mask: torch.Tensor | None = None, group: str = "agents",
                 **options):
        self.victim_q = victim_q
        self.options = check_access_options("queries", options)
        self.feature_mask = feature_mask
        self.obs_key = (group, "observation")
        self.generator = None  # one probe stream over the whole run, not the same probes every step

    def __call__(self, tensordict: TensorDictBase) -> QueryOracle:
        device = tensordict.get(self.obs_key).device
        if self.generator is None or self.generator.device != device:
            self.generator = torch.Generator(device=device)
            self.generator.manual_seed(self.options["seed"])
        return QueryOracle(self.victim_q(tensordict), n=tensordict.batch_size[0], feature_mask=self.feature_mask,
                           generator=self.generator, **self.options)


def load_surrogate(surrogate: str, team, env, device="cpu"):
    """The surrogate team of a transfer attack on ``team``: loaded with ``env`` (another map or size is
    refused there), and refused unless its network has the team's architecture and sizes."""
    from torchrl_marl_attack.pretrained import load_team, resolve_team_path

    replica = load_team(resolve_team_path(surrogate), env=env, device=device)
    if replica.qnet.config() != team.qnet.config():
        raise ValueError(f"surrogate {surrogate!r} has network {replica.qnet.config()}, the team "
                         f"{team.qnet.config()}: a replica must have the victim's architecture and sizes")
    return replica


class SurrogateTracker(TensorDictModuleBase):
    """Carries a surrogate team's GRU state along the battle, on the observations the victim saw.

    The transfer attacker runs a replica of the team (another checkpoint of the same
    architecture) beside the real one: after the team has acted, this module advances the
    replica's hidden state on the agents' observations as they were sent (the victim's
    perturbed), writing ``("next", "attack", "surrogate_rnn_hidden")`` [B, n_agents, H];
    :meth:`victim_q` gives the crafters the replica's Q-function of the victim at the current
    state. A new battle (``"is_init"``) starts from a zero state, as the team's does.
    """

    def __init__(self, qnet, victim: int, group: str = "agents"):
        super().__init__()
        self.qnet, self.victim = qnet, victim
        self.obs_key = (group, "observation")
        self.in_keys = [self.obs_key, SURROGATE_HIDDEN_KEY, "is_init"]
        self.out_keys = [("next", *SURROGATE_HIDDEN_KEY)]

    def _view(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The tensordict as the surrogate sees it: its own hidden state in the team's key."""
        view = tensordict.select(self.obs_key, "is_init", strict=False).clone(False)
        hidden = tensordict.get(SURROGATE_HIDDEN_KEY, None)
        if hidden is not None:
            view.set(("agents", "rnn_hidden"), hidden)
        return view

    def victim_q(self, tensordict: TensorDictBase):
        return self.qnet.agent_q_function(self._view(tensordict), self.victim)

    def q_of(self, agent: int):
        """``victim_q`` of another agent of the replica (several victims share one tracker)."""
        return lambda tensordict: self.qnet.agent_q_function(self._view(tensordict), agent)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self.qnet.recurrent:
            return tensordict
        view = self.qnet(self._view(tensordict))
        tensordict.set(("next", *SURROGATE_HIDDEN_KEY), view.get(("next", "agents", "rnn_hidden")))
        return tensordict


@dataclass
class AccessBinding:
    """What an :class:`AccessMode` gives the attacked policy of one battle batch: ``victim_q(agent)``, the
    ``victim_q(tensordict) -> q_fn`` factory a crafter reads agent ``agent`` through, and the ``modules`` that run
    after the team has acted (a surrogate's state tracker; empty for most modes)."""

    victim_q: Callable[[int], Callable]
    modules: tuple = ()


def register_access(cls=None, *, overwrite: bool = False):
    """Registers an :class:`AccessMode` subclass under its ``name`` with its ``options`` (name -> default). Use as a
    decorator; then ``AttackSpec(access=<name>, access_options={...})``, grids and the recipes take it.

        >>> @register_access
        ... class Delayed(AccessMode):
        ...     "The white box of the victim, as a stand-in for a mode of one's own."
        ...     name, options = "delayed_white_box", {}
        ...     def bind(self, team, env, victim, crafter, device):
        ...         return AccessBinding(lambda agent: (lambda td: team.q_function(td, agent)))
        >>> "delayed_white_box" in ACCESS
        True
        >>> ACCESS_REGISTRY.unregister("delayed_white_box")
    """

    def add(c):
        return ACCESS_REGISTRY.register_class(c, AccessMode, "register_access", overwrite=overwrite)

    return add if cls is None else add(cls)


def access_mode(name: str, options: Mapping | None = None) -> "AccessMode":
    """The registered access ``name`` built with ``options`` (checked, defaults filled in).

        >>> access_mode("queries", {"directions": 4}).config["directions"]
        4
    """
    return ACCESS_REGISTRY.get(name)(**check_access_options(name, options))


class AccessMode:
    """One way the attacker may read the victim's network (step 2's threat model): an extension point.

    A subclass declares ``name`` and ``options`` (its options with their defaults) as class attributes, checks the
    values in :meth:`check_options`, and in :meth:`bind` gives the crafters the victim's Q-function (an
    :class:`AccessBinding`). :meth:`check_team` and :meth:`check_env` refuse, before any battle, a team or env it
    cannot serve; :meth:`checkpoints` names the files its cells depend on (their digests enter a grid cell's
    signature, so a retrained file reruns them).

    Args:
        **config: the options, already checked (:func:`access_mode` builds one from a spec's options).
    """

    name: str = ""
    options: dict = {}

    def __init__(self, **config):
        self.config = dict(config)

    @classmethod
    def check_options(cls, options: dict, given: Mapping | None = None) -> None:
        """Raises ValueError naming a bad value of ``options`` (the defaults filled in; ``given``: as the user gave
        them)."""

    def check_team(self, team, crafter: str | None = None) -> None:
        """Raises :class:`~torchrl_marl_attack.teams.TeamMismatchError` for a team this access cannot read (for
        ``crafter``, the spec's crafter name)."""

    def check_env(self, team, env) -> None:
        """Raises for a team / env this access cannot serve (files loaded with ``env``); before any battle."""

    def checkpoints(self) -> dict:
        """``{name: path}`` of the files the attack reads besides the team and the adversary."""
        return {}

    def bind(self, team, env, victim: int, crafter, device) -> AccessBinding:
        """The victims' Q-functions as the crafter may read them, for battles in ``env``."""
        raise NotImplementedError


def _white_box(team, agent: int):
    return lambda td: team.q_function(td, agent)


@register_access
class WhiteBoxAccess(AccessMode):
    """``white_box`` (the paper's): the victim's own network, with its analytic Jacobian (or autograd)."""

    name, options = "white_box", {}

    def check_team(self, team, crafter: str | None = None) -> None:
        from torchrl_marl_attack.teams.protocol import TeamMismatchError

        if not team.differentiable:
            raise TeamMismatchError(f"white-box {crafter or 'crafting'!r} needs the gradient of team {team.label!r}'s scores, and its "
                                    f"module is not differentiable in the observation; use access='queries' (values "
                                    f"only) or a differentiable module")

    def bind(self, team, env, victim: int, crafter, device) -> AccessBinding:
        return AccessBinding(lambda agent: _white_box(team, agent))


@register_access
class QueriesAccess(AccessMode):
    """``queries``: the victim's values only, behind a :class:`QueryAccess` (queries counted, gradients estimated)."""

    name = "queries"
    options = {"estimator": "spsa", "directions": 8, "coordinates": None, "difference": "forward",
               "fd_step": 0.01, "max_queries": None, "reuse": 1, "seed": 0}

    @classmethod
    def check_options(cls, options: dict, given: Mapping | None = None) -> None:
        out, given = options, dict(given or {})
        if out["estimator"] not in ESTIMATORS:
            raise ValueError(f"unknown estimator {out['estimator']!r}; choose one of {list(ESTIMATORS)}")
        if out["difference"] not in DIFFERENCES:
            raise ValueError(f"unknown difference {out['difference']!r}; choose one of {list(DIFFERENCES)}")
        _positive_int_or_none("directions", out["directions"])
        _positive_int_or_none("coordinates", out["coordinates"])
        _positive_int_or_none("max_queries", out["max_queries"])
        if _positive_int_or_none("reuse", out["reuse"]) is None:
            raise ValueError("access option reuse must be an integer >= 1")
        if out["estimator"] == "zoo" and given.get("directions") is not None:
            raise ValueError("access option 'directions' is for estimator 'spsa'; zoo takes 'coordinates'")
        if out["estimator"] == "spsa" and out["coordinates"] is not None:
            raise ValueError("access option 'coordinates' is for estimator 'zoo'; spsa takes 'directions'")
        step = out["fd_step"]
        if isinstance(step, bool) or not isinstance(step, (int, float)) or not step > 0:
            raise ValueError(f"access option fd_step must be a number > 0, got {step!r}")
        if isinstance(out["seed"], bool) or not isinstance(out["seed"], int):
            raise ValueError(f"access option seed must be an integer, got {out['seed']!r}")

    def bind(self, team, env, victim: int, crafter, device) -> AccessBinding:
        # only what differs from the defaults, as a user would give it: QueryAccess checks and fills in again, and
        # a default filled in for one estimator (spsa's 'directions') must not read as given to another (zoo)
        given = {k: v for k, v in self.config.items() if v != self.options.get(k)}
        return AccessBinding(lambda agent: QueryAccess(_white_box(team, agent), feature_mask=crafter.feature_mask,
                                                       **given))


@register_access
class TransferAccess(AccessMode):
    """``transfer``: the crafter works on a surrogate replica of the team (:func:`load_surrogate`), whose recurrent
    state a :class:`SurrogateTracker` carries on what the victims saw; the result goes to the real victim."""

    name, options = "transfer", {"surrogate": None}

    @classmethod
    def check_options(cls, options: dict, given: Mapping | None = None) -> None:
        surrogate = options["surrogate"]
        if not isinstance(surrogate, str) or not surrogate.strip():
            raise ValueError(f"access 'transfer' needs surrogate=<a team .safetensors path or pretrained:NAME>, "
                             f"got {surrogate!r}")

    def check_team(self, team, crafter: str | None = None) -> None:
        from torchrl_marl_attack.teams.protocol import TeamMismatchError

        if not hasattr(team, "qnet"):
            raise TeamMismatchError(f"access='transfer' needs a surrogate replica of the team's network; team "
                                    f"{team.label!r} is not one of this project's checkpoints, for which only "
                                    f"white_box and queries are available")

    def check_env(self, team, env) -> None:
        load_surrogate(self.config["surrogate"], team, env)

    def checkpoints(self) -> dict:
        from torchrl_marl_attack.pretrained import resolve_team_path

        return {"surrogate": resolve_team_path(self.config["surrogate"])}

    def bind(self, team, env, victim: int, crafter, device) -> AccessBinding:
        surrogate = load_surrogate(self.config["surrogate"], team, env, device=device)
        tracker = SurrogateTracker(surrogate.qnet, victim)
        return AccessBinding(tracker.q_of, (tracker,))
