"""Any multi-agent task as a team env: the combat battle, VMAS built-ins, PettingZoo envs.

The team networks, the attacks and the evaluation need only one key layout, the one
:class:`~torchrl_marl_attack.envs.CombatEnv` has:

=====================================  =====================================================
key                                    value
=====================================  =====================================================
``("agents", "observation")``          float ``[*B, n_agents, obs_dim]`` (what the attacker perturbs)
``("agents", "action_mask")``          bool ``[*B, n_agents, n_actions]`` (all True where the task has none)
``("agents", "action")``               categorical (long) ``[*B, n_agents]``
``"state"``                            float ``[*B, state_dim]`` for the mixer (the agents' observations,
                                       concatenated, where the task has no global state)
``"reward"``                           float ``[*B, 1]``: the team reward (the mean of the agents' rewards)
``"done"``, ``"terminated"``           bool ``[*B, 1]``; ``"truncated"`` where the task has it
``"battle_won"``                       bool ``[*B, 1]``, only where the task has a win (the battle)
=====================================  =====================================================

:func:`make_task_env` builds any of them from a name: a combat map (``"2s3z"``), a VMAS
scenario (``"vmas:navigation"``, through TorchRL's ``VmasEnv``) or a PettingZoo parallel
env (``"pettingzoo:mpe2.simple_spread_v4"``, the module that has ``parallel_env``, through
TorchRL's ``PettingZooWrapper``; ``num_envs`` of them in a ``SerialEnv``). Its
:class:`TaskInfo` (``env.task``) says what the evaluation may read: whether there is a win
signal, and whether "the no-op is the only legal action" means "this agent is dead" (the
battle's rule, from which survival is read; elsewhere survival is absent, not wrong).

    >>> env = make_task_env("vmas:navigation", num_envs=4, seed=0, stream="eval", n_agents=3, max_steps=20)
    >>> td = env.rollout(3)
    >>> td["agents", "observation"].shape, td["next", "reward"].shape, td["state"].shape
    (torch.Size([4, 3, 3, 18]), torch.Size([4, 3, 1]), torch.Size([4, 3, 54]))
    >>> env.task.name, env.task.has_win, env.n_agents, env.n_actions
    ('vmas:navigation', False, 3, 9)
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, SerialEnv, Transform, TransformedEnv

from torchrl_marl_attack.envs.maps import MAPS
from torchrl_marl_attack.registry import Registry, RegistryNames
from torchrl_marl_attack.envs.torchrl_env import check_device, make_env
from torchrl_marl_attack.seeding import check_stream, stream_seed

__all__ = ["TaskInfo", "TaskEnv", "TeamView", "FlatLayout", "make_task_env", "TASK_FAMILIES", "TASK_FAMILY_REGISTRY",
           "register_task_family", "wrap_marl_env", "battle_seed", "observation_bounds"]


GROUP = "agents"


@dataclass(frozen=True)
class TaskInfo:
    """What the team, the attacks and the evaluation may assume of a task.

    Attributes:
        name: the task's name as :func:`make_task_env` takes it (``"2s3z"``, ``"vmas:navigation"``).
        n_agents, n_actions, obs_dim, state_dim: the sizes.
        episode_limit: the longest episode (the replay's sequence length).
        has_win: the task reports ``"battle_won"`` (else the metrics are returns only).
        noop_means_dead: action 0 is the only legal action exactly when an agent is dead
            (the battle's rule; survival is read from it only where this holds).
        continuous: the actions are vectors in a box (``n_actions`` is their size; a VMAS task made with
            ``continuous_actions=True``), played by a :class:`~torchrl_marl_attack.teams.ContinuousTeam`
            and attacked by :mod:`torchrl_marl_attack.attacks.continuous`.
    """

    name: str
    n_agents: int
    n_actions: int
    obs_dim: int
    state_dim: int
    episode_limit: int
    has_win: bool = False
    noop_means_dead: bool = False
    continuous: bool = False


@dataclass(frozen=True)
class FlatLayout:
    """The observation layout of a task that does not name its features: all continuous.

    Plays the role of :class:`~torchrl_marl_attack.envs.ObservationLayout` for the crafters'
    ``continuous_only`` (which is then every feature).
    """

    size: int

    def continuous_mask(self, device="cpu") -> torch.Tensor:
        return torch.ones(self.size, dtype=torch.bool, device=device)


class TeamView(Transform):
    """A multi-agent TorchRL env seen through the team key layout (see the module docstring).

    Writes the team reward ``"reward"`` [*B, 1] (the mean over agents of ``(group, "reward")``,
    which it removes), a ``"state"`` (the flattened observations, unless the env has one) and,
    if the env has no action mask, an all-True ``(group, "action_mask")``.

    Why a transform of ours: TorchRL has none that reduces a per-agent reward to a team
    reward or builds a mixer state from the agents' observations (its QMIX example does
    both by hand on the collected batch, which an attacked policy or the evaluation
    would each have to repeat).
    """

    def __init__(self, n_agents: int, n_actions: int, make_state: bool, make_mask: bool, group: str = GROUP):
        super().__init__(in_keys=[], out_keys=[])
        self.n_agents, self.n_actions, self.group = n_agents, n_actions, group
        self.make_state, self.make_mask = make_state, make_mask

    def _add(self, td: TensorDictBase) -> TensorDictBase:
        obs = td.get((self.group, "observation"))
        if self.make_state:
            td.set("state", obs.flatten(-2))
        if self.make_mask:
            td.set((self.group, "action_mask"),
                   torch.ones(*obs.shape[:-1], self.n_actions, dtype=torch.bool, device=obs.device))
        return td

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._add(tensordict_reset)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        reward = next_tensordict.pop((self.group, "reward"))  # [*B, n_agents, 1]
        next_tensordict.set("reward", reward.mean(-2))
        return self._add(next_tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        obs = observation_spec[self.group, "observation"]
        batch = obs.shape[:-2]
        if self.make_state:
            observation_spec["state"] = Unbounded(shape=(*batch, obs.shape[-2] * obs.shape[-1]), device=obs.device,
                                                  dtype=obs.dtype)
        if self.make_mask:
            observation_spec[self.group, "action_mask"] = Binary(
                n=self.n_actions, shape=(*obs.shape[:-1], self.n_actions), device=obs.device, dtype=torch.bool)
        return observation_spec

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        agent_reward = reward_spec[self.group, "reward"]
        batch = agent_reward.shape[:-2]
        del reward_spec[self.group, "reward"]
        if not reward_spec[self.group].keys():
            del reward_spec[self.group]
        reward_spec["reward"] = Unbounded(shape=(*batch, 1), device=agent_reward.device, dtype=agent_reward.dtype)
        return reward_spec


class TaskEnv(TransformedEnv):
    """A task in the team key layout, with its :class:`TaskInfo` (``env.task``).

    Has what the library reads of :class:`~torchrl_marl_attack.envs.CombatEnv`: ``n_agents``,
    ``n_actions``, ``layout`` (a :class:`FlatLayout`) and ``map`` (here the :class:`TaskInfo`:
    ``map.name``, ``map.episode_limit``).
    """

    def __init__(self, env: EnvBase, transform: Transform, task: TaskInfo):
        super().__init__(env, transform)
        self.__dict__["_task"] = task

    @property
    def task(self) -> TaskInfo:
        return self.__dict__["_task"]

    @property
    def map(self) -> TaskInfo:
        return self.task

    @property
    def battle(self):
        """None: a task is not the battle (no scripted enemy, no absent agents). Defined here so that
        ``getattr(env, "battle", None)`` never reaches a ``SerialEnv`` not yet started, whose attribute
        lookup recurses instead of raising AttributeError."""
        return None

    @property
    def n_agents(self) -> int:
        return self.task.n_agents

    @property
    def n_actions(self) -> int:
        return self.task.n_actions

    @property
    def layout(self):
        """The features' names where the task has them (SMAC maps the battle also has), else a :class:`FlatLayout`."""
        return self.__dict__.get("_layout") or FlatLayout(self.task.obs_dim)


def _family(name: str) -> tuple[str, str]:
    if not isinstance(name, str) or not name:
        raise ValueError(f"a task name must be a non-empty string, got {name!r}")
    if ":" not in name:
        return "combat", name
    family, rest = name.split(":", 1)
    if family not in TASK_FAMILIES:
        raise ValueError(f"unknown task family {family!r} in {name!r}; valid: {list(TASK_FAMILIES)} "
                         f"(e.g. '2s3z', 'vmas:navigation', 'pettingzoo:mpe2.simple_spread_v4')")
    return family, rest


def _battle_seed(seed, stream):
    """The generator seed of ``seed`` in ``stream``, folded to 31 bits: VMAS and PettingZoo seed numpy's
    legacy generator, which takes 32 (a ``SerialEnv`` adds the sub-env's index)."""
    if stream is None:
        return seed
    return stream_seed(check_stream(stream), seed) % 2**31


def make_task_env(name: str, num_envs: int = 1, device="cpu", seed: int | None = None, stream: str | None = None,
                  max_steps: int | None = None, **kwargs):
    """``num_envs`` parallel episodes of task ``name`` in the team key layout.

    Args:
        name: a combat map (``"2s3z"``, also ``"combat:2s3z"``), ``"vmas:<scenario>"``,
            ``"pettingzoo:<module>"`` (a module with ``parallel_env``, e.g.
            ``"pettingzoo:mpe2.simple_spread_v4"``; PettingZoo's own are
            ``"pettingzoo:pettingzoo.sisl.pursuit_v4"`` and the like) or ``"smacv2:<map>"`` (StarCraft II
            through TorchRL's ``SMACv2Env``, :mod:`~torchrl_marl_attack.envs.smac`). Actions must be discrete.
        num_envs, device: the batch and where it runs.
        seed, stream: as :class:`~torchrl_marl_attack.envs.CombatEnv`: the episodes of ``seed`` in
            seed stream ``stream`` (never another stream's).
        max_steps: the episode limit of a VMAS scenario (required there) or, for PettingZoo, the
            ``max_cycles`` it passes to ``parallel_env`` (required too); the combat map has its own.
        **kwargs: the combat env's options (``enemy_ai``, ``absent_agents``, ...), the VMAS
            scenario's or the PettingZoo env's constructor arguments.

    A combat map gives a :class:`~torchrl_marl_attack.envs.CombatEnv` (which has the layout
    natively, a win and the no-op rule); the others a :class:`TaskEnv`.
    """
    family, rest = _family(name)
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    device = check_device(device)
    return TASK_FAMILY_REGISTRY.get(family)(rest, name=name, num_envs=num_envs, device=device, seed=seed,
                                            stream=stream, max_steps=max_steps, **kwargs)


def register_task_family(name: str, make, overwrite: bool = False):
    """Registers a task family: ``make_task_env("<name>:<rest>", ...)`` then calls ``make(rest, name=, num_envs=,
    device=, seed=, stream=, max_steps=, **kwargs)``, which returns the env in the team key layout (a TorchRL
    multi-agent env of one group: :func:`wrap_marl_env` puts it there). ``seed`` / ``stream`` are the user's: a
    family draws its generator seed with :func:`battle_seed`, never another stream's.

        >>> sorted(TASK_FAMILIES)
        ['combat', 'pettingzoo', 'smacv2', 'vmas']
    """
    if not callable(make):
        raise TypeError(f"make must be callable, got {type(make).__name__}")
    return TASK_FAMILY_REGISTRY.register(name, make, overwrite=overwrite)


def battle_seed(seed, stream):
    """The generator seed of the user's ``seed`` in ``stream`` for a task family (31 bits; ``stream=None``: the
    raw seed); an unknown stream is refused."""
    return _battle_seed(seed, stream)


def _combat(rest, *, name, num_envs, device, seed, stream, max_steps, **kwargs):
    if rest not in MAPS:
        raise ValueError(f"unknown combat map {rest!r}; registered maps: {sorted(MAPS)}")
    if max_steps is not None:
        raise ValueError(f"max_steps does not apply to the combat map {rest!r} (its episode limit is the map's)")
    return make_env(rest, num_envs=num_envs, device=device, seed=seed, stream=stream, **kwargs)


def _smacv2(rest, *, name, num_envs, device, seed, stream, max_steps, **kwargs):
    from torchrl_marl_attack.envs.smac import make_smacv2_env

    if max_steps is not None:
        raise ValueError(f"max_steps does not apply to {name!r} (SMAC's episode limit is the map's)")
    return make_smacv2_env(rest, num_envs=num_envs, device=device, seed=_battle_seed(seed, stream), **kwargs)


def _check_max_steps(name, max_steps):
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"task {name!r} needs max_steps, an integer >= 1 (the episode limit), got {max_steps!r}")


def _vmas(rest, *, name, num_envs, device, seed, stream, max_steps, **kwargs):
    from torchrl.envs import VmasEnv
    from vmas import scenarios as vmas_scenarios

    if rest not in vmas_scenarios:
        raise ValueError(f"unknown VMAS scenario {rest!r}; VMAS has {sorted(vmas_scenarios)}")
    _check_max_steps(name, max_steps)
    seed = _battle_seed(seed, stream)  # an unknown stream is refused before anything is built
    continuous = bool(kwargs.pop("continuous_actions", False))
    base = VmasEnv(rest, num_envs=num_envs, device=device, continuous_actions=continuous,
                   categorical_actions=not continuous, max_steps=max_steps, seed=seed, **kwargs)
    return wrap_marl_env(base, name, max_steps, continuous=continuous)


def _pettingzoo(rest, *, name, num_envs, device, seed, stream, max_steps, **kwargs):
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import MarlGroupMapType

    try:
        module = importlib.import_module(rest)
    except ImportError as err:
        raise ValueError(f"PettingZoo env module {rest!r} cannot be imported ({err}); name a module with "
                         f"parallel_env, e.g. 'mpe2.simple_spread_v4' (pip install mpe2)") from None
    if not hasattr(module, "parallel_env"):
        raise ValueError(f"{rest!r} has no parallel_env; name a PettingZoo env module such as 'mpe2.simple_spread_v4'")
    _check_max_steps(name, max_steps)
    seed = _battle_seed(seed, stream)
    if kwargs.pop("continuous_actions", False):
        raise ValueError(f"continuous_actions=True: the continuous-action tasks are VMAS's; {name!r} is not one")

    def one():
        return PettingZooWrapper(module.parallel_env(max_cycles=max_steps, **kwargs), categorical_actions=True,
                                 use_mask=False, device=device, group_map=MarlGroupMapType.ALL_IN_ONE_GROUP)

    base = SerialEnv(num_envs, one, device=device)
    if seed is not None:
        base.set_seed(seed)
    return wrap_marl_env(base, name, max_steps)


def wrap_marl_env(base: EnvBase, name: str, max_steps: int, continuous: bool = False) -> "TaskEnv":
    """A TorchRL multi-agent env (one group ``"agents"``, discrete actions, or a box with ``continuous``) in the team
    key layout (:class:`TeamView`), with its :class:`TaskInfo`: what a registered task family returns."""
    keys = base.observation_spec.keys(True)
    if (GROUP, "observation") not in keys:
        raise ValueError(f"task {name!r} has no ({GROUP!r}, 'observation'); its observation keys are "
                         f"{sorted(map(str, keys))}: the team layout needs every agent in one group {GROUP!r}")
    obs_spec = base.observation_spec[GROUP, "observation"]
    n_agents, obs_dim = obs_spec.shape[-2], obs_spec.shape[-1]
    action = base.full_action_spec[GROUP, "action"]
    if continuous:
        if not isinstance(action, Bounded):
            raise ValueError(f"task {name!r} has {type(action).__name__} actions, not a box")
        task = TaskInfo(name=name, n_agents=n_agents, n_actions=int(action.shape[-1]), obs_dim=obs_dim,
                        state_dim=base.observation_spec["state"].shape[-1] if "state" in keys else n_agents * obs_dim,
                        episode_limit=max_steps, continuous=True)
        view = TeamView(n_agents, task.n_actions, make_state="state" not in keys, make_mask=False)
        return TaskEnv(base, view, task)
    if not isinstance(action, Categorical):
        raise ValueError(f"task {name!r} has {type(action).__name__} actions; the team (QMIX) and the attacks need one "
                         f"discrete action per agent (a PettingZoo env: pass its discrete-action option, e.g. "
                         f"continuous_actions=False)")
    n_actions = int(action.space.n)
    has_state = "state" in keys
    state_dim = base.observation_spec["state"].shape[-1] if has_state else n_agents * obs_dim
    task = TaskInfo(name=name, n_agents=n_agents, n_actions=n_actions, obs_dim=obs_dim, state_dim=state_dim,
                    episode_limit=max_steps)
    view = TeamView(n_agents, n_actions, make_state=not has_state, make_mask=(GROUP, "action_mask") not in keys)
    return TaskEnv(base, view, task)




TASK_FAMILY_REGISTRY = Registry("task family")
for _name, _make in (("combat", _combat), ("vmas", _vmas), ("pettingzoo", _pettingzoo), ("smacv2", _smacv2)):
    register_task_family(_name, _make)
#: the registered task families (live: a family registered later is in it)
TASK_FAMILIES = RegistryNames(TASK_FAMILY_REGISTRY)


def observation_bounds(env) -> tuple[float, float]:
    """The range every observation feature lies in, for the crafters' ``bounds``.

    The spec's bounds where they are one finite interval for all features (the battle's
    [-1, 1]); else unbounded, so that a crafter never clips a feature the task does not.
    """
    spec = env.observation_spec[GROUP, "observation"]
    if isinstance(spec, Bounded):
        lo, hi = spec.space.low, spec.space.high
        if bool((lo == lo.flatten()[0]).all()) and bool((hi == hi.flatten()[0]).all()):
            lo, hi = float(lo.flatten()[0]), float(hi.flatten()[0])
            if lo > -float("inf") and hi < float("inf"):
                return lo, hi
    return -float("inf"), float("inf")
