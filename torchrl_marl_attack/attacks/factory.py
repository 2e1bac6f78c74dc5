"""Build attack policies by name, with clear errors before any battle starts."""

from __future__ import annotations

from tensordict.nn import TensorDictSequential

from torchrl_marl_attack.attacks.crafters import CRAFTER_REGISTRY
from torchrl_marl_attack.registry import Registry, RegistryNames, RegistryOptions
from torchrl_marl_attack.attacks.targets import (
    DirectControl,
    LearnedTarget,
    LocalWorstTarget,
    QMixWorstTarget,
    RandomTarget,
    TargetPolicy,
)

__all__ = ["TARGET_POLICIES", "TARGET_REGISTRY", "register_target", "CRAFTERS", "CRAFTER_OPTIONS", "make_target_policy", "make_direct_control_policy",
           "make_crafter", "check_crafter_options"]

#: The target policies by name: ``factory(team, victim, n_agents, adversary=None, seed=None) -> TargetPolicy``
#: (:func:`register_target`); the built-in ones below.
TARGET_REGISTRY = Registry("target policy")


def register_target(name: str, factory=None, *, overwrite: bool = False):
    """Registers target policy ``name``: ``factory(team, victim, n_agents, adversary=None, seed=None)`` returns a
    :class:`~torchrl_marl_attack.attacks.targets.TargetPolicy` (it reads what the team policy wrote: the scores
    ``("agents", "action_value")``, the mask, the state). Use directly or as a decorator; then
    ``AttackSpec(target=name)``, grids and the recipes take it.

        >>> from torchrl_marl_attack.attacks.targets import TargetPolicy
        >>> class FirstLegal(TargetPolicy):
        ...     in_keys = [("agents", "action_mask")]
        ...     def choose(self, tensordict, mask):
        ...         return mask.long().argmax(-1)
        >>> _ = register_target("first_legal", lambda team, victim, n_agents, adversary=None, seed=None:
        ...                     FirstLegal(victim, n_agents))
        >>> "first_legal" in TARGET_POLICIES
        True
        >>> TARGET_REGISTRY.unregister("first_legal")
    """

    def add(f):
        if not callable(f):
            raise TypeError(f"register_target takes a factory (team, victim, n_agents, adversary, seed), got {f!r}")
        return TARGET_REGISTRY.register(name, f, overwrite=overwrite)

    return add if factory is None else add(factory)


def _learned(name):
    def make(team, victim, n_agents, adversary=None, seed=None):
        if adversary is None:
            raise ValueError(f"target policy {name!r} needs a trained adversary checkpoint")
        if len(adversary.victims) > 1:
            raise ValueError(f"the {name} adversary is a joint one, for victims {adversary.victims} together: attack "
                             f"them all (AttackSpec(victims={adversary.victims}, adversary=...)), not victim {victim} "
                             f"alone")
        if adversary.victim != victim:
            raise ValueError(f"the {name} adversary was trained for victim {adversary.victim}, not victim {victim}")
        return LearnedTarget(adversary.network, victim, n_agents, state_key="state" if adversary.state_dim else None)

    return make


def _qmix_worst(name):
    def make(team, victim, n_agents, adversary=None, seed=None):  # one victim: its joint action is its action
        return QMixWorstTarget(team.require_mixer(f"target {name!r}"), victim, n_agents)

    return make


register_target("random", lambda team, victim, n_agents, adversary=None, seed=None: RandomTarget(victim, n_agents, seed=seed))
register_target("lw", lambda team, victim, n_agents, adversary=None, seed=None: LocalWorstTarget(victim, n_agents))
register_target("qmix_worst", _qmix_worst("qmix_worst"))
register_target("qmix_worst_joint", _qmix_worst("qmix_worst_joint"))
register_target("ow", _learned("ow"))
register_target("owr", _learned("owr"))

#: Target-policy names accepted by :func:`make_target_policy` (and the recipes): the registry's, live.
TARGET_POLICIES = RegistryNames(TARGET_REGISTRY)


def make_target_policy(name: str, team, victim: int, n_agents: int, adversary=None, seed: int | None = None) -> TargetPolicy:
    """The target policy ``name`` for ``victim`` of ``team``.

    Args:
        name: one of :data:`TARGET_POLICIES`.
        team: a team of the protocol (:class:`~torchrl_marl_attack.teams.TeamProtocol`); its mixer serves
            QMIX Worst (a team without one is refused for it).
        victim: the attacked agent's index.
        n_agents: the team size (a victim outside it is refused).
        adversary: for ``"ow"`` / ``"owr"``, an
            :class:`~torchrl_marl_attack.pretrained.Adversary` (its network is used).
        seed: seed of the random target.
    """
    return TARGET_REGISTRY.get(str(name).strip().lower())(team, victim, n_agents, adversary=adversary, seed=seed)


def make_direct_control_policy(team, target: TargetPolicy | None) -> TensorDictSequential:
    """The team's greedy policy, then (if ``target``) the victim's action overridden by it."""
    policy = team.policy()
    if target is None:
        return policy
    return TensorDictSequential(policy, target, DirectControl(target.victim))


#: Crafter names accepted by :func:`make_crafter` (and the recipes): the names of
#: :data:`~torchrl_marl_attack.attacks.crafters.CRAFTER_REGISTRY`, a crafter registered later included.
CRAFTERS = RegistryNames(CRAFTER_REGISTRY)

_COMMON_OPTIONS = {"continuous_only": False, "max_l0": None, "max_l1": None, "max_linf": None}

#: The options each crafter of :func:`make_crafter` takes, with their defaults: the one
#: place where the crafters' defaults are set for the factory and the recipes. An option
#: missing from a crafter's entry does not apply to it and is refused.
#:
#: * every crafter: ``continuous_only`` (perturb only the layout's continuous features,
#:   the paper's variant), the budgets ``max_l0``, ``max_l1``, ``max_linf`` (None: no budget);
#: * ``fgsm`` (untargeted): ``epsilon``;
#: * ``itfgsm``: ``epsilon`` (the Linf radius), ``step_size``, ``max_iter`` (None:
#:   ``epsilon / step_size + 1``), ``on_failure``;
#: * ``jsma``: ``theta``, ``max_iter``, ``compile``, ``on_failure``;
#: * ``djsma``: ``thetas`` (increasing, each tried from the clean input), ``keep``
#:   (``"first"`` success or the ``"cheapest"`` in L1), ``max_iter`` (per theta),
#:   ``compile``, ``on_failure``.
#:
#: Read from each crafter class's ``options`` (:func:`~torchrl_marl_attack.attacks.crafters.register_crafter`):
#: the one place where a crafter's defaults are set.
CRAFTER_OPTIONS = RegistryOptions(CRAFTER_REGISTRY, _COMMON_OPTIONS)

# why an option another crafter takes does not apply here, where there is more to say than "it does not"
_WHY_NOT = {("fgsm", "on_failure"): "fgsm is untargeted: it has no target to fail; "}

def _known_options() -> list[str]:
    """Every option name some registered crafter takes."""
    return sorted({k for opts in CRAFTER_OPTIONS.values() for k in opts})


def _resolve_options(name: str, options: dict) -> dict:
    """``name``'s options: ``options`` over the defaults of :data:`CRAFTER_OPTIONS`, checked.

    An option given as None is not set (its default is used) and is never refused,
    so that a config may list every option of every crafter as ``null``; any other
    option that ``name`` does not take is a ValueError (an unknown name always is,
    even as None: a typo in a config should not pass unseen).
    """
    name = str(name).lower()
    if name not in CRAFTER_OPTIONS:
        raise ValueError(f"unknown crafter {name!r}; choose one of {list(CRAFTERS)}")
    takes = CRAFTER_OPTIONS[name]
    for key, value in options.items():
        if key not in _known_options():
            raise ValueError(f"unknown crafter option {key!r} for crafter {name!r}; {name} takes {sorted(takes)}")
        if key not in takes and value is not None:
            users = [c for c in CRAFTERS if key in CRAFTER_OPTIONS[c]]
            raise ValueError(f"option {key!r} does not apply to crafter {name!r} ({_WHY_NOT.get((name, key), '')}"
                             f"it is an option of {users}); {name} takes {sorted(takes)}")
    return {**takes, **{k: v for k, v in options.items() if v is not None}}


def _construct(name: str, opts: dict, feature_mask=None, bounds=None):
    """The crafter ``name`` from resolved ``opts`` (``continuous_only`` already taken out).

    The crafters' constructors are the one place where option values are checked
    (``theta > 0``, increasing ``thetas``, ...); a value of the wrong type is a
    ValueError there too, not a TypeError from deep inside.
    """
    if "thetas" in opts:
        try:
            if isinstance(opts["thetas"], str):
                raise TypeError
            opts["thetas"] = list(opts["thetas"])
        except TypeError:
            raise ValueError(f"option 'thetas' of crafter {name!r} must be a list of step sizes, "
                             f"got {opts['thetas']!r}") from None
    try:
        crafter = CRAFTER_REGISTRY.get(name)
        return crafter(feature_mask=feature_mask, **({} if bounds is None else {"bounds": tuple(bounds)}), **opts)
    except TypeError as e:
        raise ValueError(f"an option value of crafter {name!r} has the wrong type ({e}); options given: {opts}") from None


def check_crafter_options(name: str | None, options: dict | None = None) -> dict:
    """Checks ``options`` for crafter ``name`` by :func:`make_crafter`'s own rules; no crafter is kept.

    The names (an unknown option, or one that ``name`` does not take, is refused; None
    means the default), then the values, by the crafter's own constructor, run once
    without a feature mask and thrown away (microseconds; nothing is compiled). With
    ``name`` None (no crafter) every option must be None: an option set for no crafter
    would be ignored, so it is refused. Returns the options ``name`` would run with
    (defaults filled in; ``{}`` without a crafter).

    Example:
        >>> check_crafter_options("jsma", {"theta": 0.9, "epsilon": None})["theta"]
        0.9
        >>> check_crafter_options("jsma", {"theta": 0.0})
        Traceback (most recent call last):
            ...
        ValueError: theta must be > 0, got 0.0
        >>> check_crafter_options(None, {"theta": 0.9})  # doctest: +ELLIPSIS
        Traceback (most recent call last):
            ...
        ValueError: crafter option 'theta'=0.9 is set but there is no crafter; choose a crafter of [...] ...
    """
    options = dict(options or {})
    if name is None:
        for key, value in options.items():
            if key not in _known_options():
                raise ValueError(f"unknown crafter option {key!r}; the crafters' options are {_known_options()}")
            if value is not None:
                raise ValueError(f"crafter option {key!r}={value!r} is set but there is no crafter; choose a crafter "
                                 f"of {list(CRAFTERS)} (with the perturb threat model) or leave the options unset")
        return {}
    name = str(name).lower()
    opts = _resolve_options(name, options)
    rest = dict(opts)
    rest.pop("continuous_only")  # needs the env's layout: make_crafter checks that one
    _construct(name, rest)
    return opts


def make_crafter(name: str, layout=None, bounds=None, **options):
    """The crafter ``name`` with its ``options``; every check before any battle.

    Args:
        name: one of :data:`CRAFTERS`: ``fgsm`` (untargeted), ``itfgsm``, ``jsma``
            (fixed ``theta``), ``djsma`` (increasing ``thetas``).
        layout: the env's :class:`~torchrl_marl_attack.envs.ObservationLayout`, needed
            for ``continuous_only``.
        bounds: the range of the observation features, a property of the env rather than of the
            attack (:func:`~torchrl_marl_attack.envs.tasks.observation_bounds`); None: the battle's [-1, 1].
        **options: the options ``name`` takes, listed with their defaults in
            :data:`CRAFTER_OPTIONS` (``max_iter``: JSMA family default 20, it-FGSM
            default from its epsilon and step size; ``compile``: fuse JSMA's pair
            search with ``torch.compile``; ``on_failure``: ``keep`` (send the last
            attempt where the target was not reached) or ``clean`` (send the clean
            observation there), targeted crafters only). An option given as None
            takes its default; any other option the crafter does not take, and any
            unknown name, is a ValueError that names the options it takes.

    Example:
        >>> make_crafter("jsma", theta=0.9, epsilon=None).theta     # None: not set
        0.9
        >>> make_crafter("fgsm", theta=0.9)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
            ...
        ValueError: option 'theta' does not apply to crafter 'fgsm' ...; fgsm takes ['continuous_only', 'epsilon', ...]
    """
    name = str(name).lower()
    opts = _resolve_options(name, options)
    feature_mask = None
    if opts.pop("continuous_only"):
        if layout is None:
            raise ValueError("continuous_only needs the env's observation layout (env.layout)")
        feature_mask = layout.continuous_mask()
    return _construct(name, opts, feature_mask, bounds)
