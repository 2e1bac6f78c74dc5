"""The SMAC-like combat battle as a VMAS scenario.

:class:`CombatScenario` is a regular ``vmas`` ``BaseScenario``: one VMAS agent per
unit (allies are policy agents, enemies are scripted agents with an
``action_script``, so they stay out of the policy group), batched over every
environment, with the battle rules of :mod:`torchrl_marl_attack.envs.battle`
resolved in ``post_step``. Each ally's action is one SMAC action index (0 no-op,
1 stop, 2-5 move north/south/east/west, ``6 + k`` attack enemy ``k``), legal where
``info["action_mask"]`` (float32 0/1, ``[num_envs, n_actions]`` per agent) is 1.
It plays with VMAS's two action forms.

Discrete actions (``continuous_actions=False``, the natural form): each ally has
``Discrete(n_actions)`` actions, VMAS's own discrete-action API
(``discrete_action_nvec=[n_actions]``); pass one integer index per env::

    >>> import torch, vmas
    >>> from torchrl_marl_attack.envs.scenario import CombatScenario
    >>> env = vmas.make_env(CombatScenario(), num_envs=4, continuous_actions=False,
    ...                     map_name="2s3z", seed=0)
    >>> obs, infos = env.reset(return_info=True)
    >>> env.action_space[0]
    Discrete(11)
    >>> g = torch.Generator().manual_seed(0)
    >>> for _ in range(5):   # random legal actions, read from the mask
    ...     actions = [torch.multinomial(info["action_mask"], 1, generator=g) for info in infos]
    ...     obs, rews, dones, infos = env.step(actions)
    >>> obs[0].shape, infos[0]["action_mask"].dtype
    (torch.Size([4, 96]), torch.float32)

Continuous index form (``continuous_actions=True``): the same index passed as a
float, ``[num_envs, 1]``; it must be integral (``2.0``, not ``2.4``)::

    >>> env = vmas.make_env(CombatScenario(), num_envs=4, continuous_actions=True,
    ...                     map_name="3m", seed=0)
    >>> obs = env.reset()
    >>> stop = [torch.ones(4, 1) for _ in env.agents]   # action index 1 = stop
    >>> obs, rews, dones, infos = env.step(stop)
    >>> obs[0].shape
    torch.Size([4, 42])
    >>> env.step([torch.tensor([[1.0], [2.4], [1.0], [1.0]]) for _ in env.agents])
    Traceback (most recent call last):
    ...
    ValueError: action 2.4 of agent 0 (ally_0_marine) in battle 1 is not an integer action index; valid: 0..8 (legal ones where info['action_mask'] is 1)

Bad actions raise ``TypeError``/``ValueError`` naming the battle (VMAS env index),
the agent and the value, before the battles change: a non-integral, NaN or
out-of-range index, and an action the mask forbids (see
:meth:`~torchrl_marl_attack.envs.battle.Battle.check_actions`). VMAS checks the
action first, with ``assert``: a NaN, an index outside ``0..n_actions-1`` in the
discrete form or beyond ``±(n_actions - 1)`` in the continuous one fails there with
an ``AssertionError``, before this scenario sees it; under ``python -O`` it reaches
the scenario's own checks. A non-integral *discrete* action is floored by VMAS
before the scenario sees it (VMAS behaviour), the continuous form refuses it.

Through TorchRL, ask for discrete actions explicitly (``VmasEnv`` defaults to
``continuous_actions=True``, whatever ``categorical_actions`` says); the mask is
under ``("agents", "info", "action_mask")``, float32 as ``VmasEnv`` casts every
info::

    >>> from torchrl.envs import VmasEnv
    >>> env = VmasEnv(CombatScenario(), num_envs=4, continuous_actions=False,
    ...               categorical_actions=True, map_name="2s3z", seed=0)
    >>> td = env.reset()
    >>> mask = td["agents", "info", "action_mask"]
    >>> mask.shape, mask.dtype
    (torch.Size([4, 5, 11]), torch.float32)
    >>> td["agents", "action"] = torch.multinomial(mask.flatten(0, 1), 1).view(4, 5)
    >>> td = env.step(td)
    >>> td["next", "agents", "observation"].shape
    torch.Size([4, 5, 96])

TorchRL users should prefer :func:`torchrl_marl_attack.make_env`, which adds a
categorical action spec with a boolean mask, a vectorised reset and SMAC's
truncation.
"""

from __future__ import annotations

import sys
import weakref

import torch
from vmas.simulator.core import Agent, Sphere, World
from vmas.simulator.dynamics.common import Dynamics
from vmas.simulator.environment import Environment
from vmas.simulator.scenario import BaseScenario

from torchrl_marl_attack.envs.battle import Battle, BattleConfig
from torchrl_marl_attack.envs.observations import ObservationLayout, features

__all__ = ["CombatScenario", "CombatWorld"]


class CombatWorld(World):
    """A VMAS world whose units move by the battle's kinematic rules.

    StarCraft units move at a fixed speed along their orders rather than under
    forces, so VMAS's force integration is replaced by nothing here: positions are
    written by the battle in ``post_step`` (and mirrored into the entity states).
    """

    def step(self):  # noqa: D102 - see class docstring
        return None


def _format_value(value: float) -> str:
    """An action value as a user wrote it: ``2`` for 2.0, ``2.4``, ``nan``."""
    if value == value and abs(value) != float("inf") and value == int(value):
        return str(int(value))
    return f"{value:g}"


def _calling_environment(scenario: "CombatScenario") -> Environment | None:
    """The VMAS ``Environment`` that drives ``scenario``, found on the call stack.

    VMAS tells a scenario nothing about the action form (continuous or discrete)
    and converts a discrete index into a number in ``[-u_range, u_range]`` before
    the scenario sees it, so reading an action back needs the form. It is read from
    the Environment that is calling (``reset``, ``step``): VMAS resets the world
    in its constructor after setting ``continuous_actions``.
    """
    frame = sys._getframe(1)
    for _ in range(16):
        if frame is None:
            return None
        candidate = frame.f_locals.get("self")
        if isinstance(candidate, Environment) and candidate.scenario is scenario:
            return candidate
        frame = frame.f_back
    return None


class SmacOrderDynamics(Dynamics):
    """VMAS dynamics for a one-number SMAC order: no force, the battle moves units.

    VMAS's built-in dynamics turn actions into forces; a SMAC action is an order
    (stop, move, attack unit k) that the battle resolves kinematically.
    """

    @property
    def needed_action_size(self) -> int:
        return 1

    def process_action(self) -> None:
        self.agent.state.force = torch.zeros_like(self.agent.state.pos)


def _no_script(agent: Agent, world: World) -> None:
    """Enemies are driven by the battle's scripted AI inside ``post_step``."""
    agent.action.u = torch.zeros(agent.batch_dim, 1, device=agent.device)


class CombatScenario(BaseScenario):
    """SMAC-style micromanagement on one of the registered maps.

    One policy agent per ally with ``n_actions`` SMAC actions: ``Discrete(n_actions)``
    with ``continuous_actions=False`` (VMAS's ``discrete_action_nvec=[n_actions]``),
    or the index as a float in ``Box(-(n_actions - 1), n_actions - 1)`` with
    ``continuous_actions=True``; see the module docstring for both, and for what is
    refused. ``info(agent)["action_mask"]`` is the agent's legal actions (float32
    0/1), ``info(agent)["state"]`` SMAC's global state, ``info(agent)["won"]``.

    Example (discrete):
        >>> import torch, vmas
        >>> env = vmas.make_env(CombatScenario(), num_envs=2, continuous_actions=False, map_name="3m")
        >>> obs, infos = env.reset(return_info=True)
        >>> env.step([torch.full((2,), 6) for _ in env.agents])   # attack enemy 0: out of range
        Traceback (most recent call last):
        ...
        ValueError: action 6 (attack enemy 0) of agent 0 in battle 0 is not available (action mask allows [1 (stop), 2 (move north), 3 (move south), 4 (move east), 5 (move west)]); sample actions under the action mask

    Scenario kwargs (pass them to ``vmas.make_env`` or ``make_env``):
        map_name: registered map, default ``"2s3z"``.
        last_action_obs: append the agent's last action one-hot (default True).
        agent_id_obs: append the agent id one-hot (default True).
        scripted_allies: the allies follow the scripted AI too (mirror match).
        absent_agents: allies that start every battle dead (diagnostic).
        enemy_ai: the scripted AI's targeting, ``"sticky"`` (default), ``"nearest"`` or ``"focus"``.
        compile_battle: run the battle's step through ``torch.compile``, bit for bit the same
            (see :class:`~torchrl_marl_attack.envs.battle.Battle`); default False.
        seed: seed of the battle's start-position generator (``vmas.make_env``
            takes ``seed`` for itself: with VMAS the generator is seeded from VMAS's
            seeded RNG at the first reset, so ``vmas.make_env(seed=...)`` is
            reproducible; ``scenario.battle.seed(s)`` reseeds it).
    """

    def make_world(self, batch_dim: int, device: torch.device, **kwargs) -> World:
        map_name = kwargs.pop("map_name", "2s3z")
        self.last_action_obs = kwargs.pop("last_action_obs", True)
        self.agent_id_obs = kwargs.pop("agent_id_obs", True)
        config = BattleConfig(scripted_allies=kwargs.pop("scripted_allies", False),
                              absent_agents=tuple(kwargs.pop("absent_agents", ())),
                              enemy_ai=kwargs.pop("enemy_ai", "sticky"))
        seed = kwargs.pop("seed", None)
        compile_battle = kwargs.pop("compile_battle", False)
        # Without a seed the generator is seeded at the first reset, which VMAS's
        # constructor runs after seeding its RNG: vmas.make_env(seed=...) is reproducible.
        self._seed_at_first_reset = seed is None
        if kwargs:
            raise TypeError(f"CombatScenario got unknown arguments {sorted(kwargs)}; valid: "
                            "map_name, last_action_obs, agent_id_obs, scripted_allies, absent_agents, enemy_ai, seed, "
                            "compile_battle")
        self.battle = Battle(map_name, batch_size=batch_dim, device=device, config=config, seed=seed or 0,
                             compile=compile_battle)
        b = self.battle
        self.layout = ObservationLayout.for_battle(b, self.last_action_obs, self.agent_id_obs)
        w, h = b.map.size
        world = CombatWorld(batch_dim, device, x_semidim=w / 2, y_semidim=h / 2)
        names = b.map.allies + b.map.enemies
        for u, unit in enumerate(names):
            ally = u < b.n_agents
            index = u if ally else u - b.n_agents
            agent = Agent(
                name=f"{'ally' if ally else 'enemy'}_{index}_{unit}",
                shape=Sphere(float(b.radius[u])),
                movable=False,
                rotatable=False,
                collide=False,
                u_range=float(b.n_actions - 1),
                action_size=1,
                discrete_action_nvec=[b.n_actions],
                color=(0.2, 0.4, 0.9) if ally else (0.9, 0.3, 0.2),
                action_script=None if ally else _no_script,
                dynamics=SmacOrderDynamics(),
            )
            world.add_agent(agent)
        self._pending = torch.zeros(batch_dim, b.n_agents, dtype=torch.long, device=device)
        # the allies' VMAS actions as VMAS hands them over (float u), read in post_step
        self._pending_u = torch.zeros(batch_dim, b.n_agents, device=device)
        self._ally_index = {agent.name: i for i, agent in enumerate(world.policy_agents)}
        self._environment = None  # weakref to the driving vmas Environment, see _continuous_actions
        self.last_step: dict[str, torch.Tensor] = {}
        return world

    # ------------------------------------------------------------- resets
    def reset_world_at(self, env_index: int | None = None) -> None:
        self._find_environment()
        if self._seed_at_first_reset:
            self._seed_at_first_reset = False
            self.battle.seed(int(torch.randint(0, 2**62, (1,))))
        mask = None
        if env_index is not None:
            mask = torch.zeros(self.battle.batch_size, dtype=torch.bool, device=self.battle.device)
            mask[env_index] = True
        self.reset_where(mask)

    def reset_where(self, mask: torch.Tensor | None) -> None:
        """Vectorised reset of the battles where ``mask`` is True (all if None).

        Only the reset battles' observations, masks and state are recomputed;
        the cached tensors are replaced, not written in place, because the last
        step's outputs may still be referenced (they are its "next" values).
        """
        b = self.battle
        if mask is None or not hasattr(self, "obs"):
            b.reset(mask)
            self._refresh()
            return
        mask = mask.reshape(b.batch_size).to(device=b.device, dtype=torch.bool)
        index = mask.nonzero().squeeze(1)
        before = b.distances()  # cached: the distances of the battles that go on
        b.reset(mask)
        if index.numel() == 0:
            b._distance_cache = (b.pos, b.pos._version, before)
            return
        view = b.select(index)
        dist = view.distances()
        sub_mask, sub_obs, sub_state = features(view, self.last_action_obs, self.agent_id_obs)
        self.obs = self.obs.index_put((index,), sub_obs)
        self.mask = self.mask.index_put((index,), sub_mask)
        self.state = self.state.index_put((index,), sub_state)
        b._distance_cache = (b.pos, b.pos._version, before.index_put((index,), dist))
        self._sync_vmas_positions()

    # ------------------------------------------------------------- stepping
    def process_action(self, agent: Agent) -> None:
        if agent.action_script is not None:
            return  # the enemies: the battle's scripted AI moves them in post_step
        self._pending_u[:, self._ally_index[agent.name]] = agent.action.u[:, 0]

    def post_step(self) -> None:
        """VMAS's step: reads the allies' actions back, checks them, steps the battles."""
        self.step_battle(self._read_actions(self._pending_u))

    def step_battle(self, actions: torch.Tensor, validate: bool = True) -> None:
        """Advances every battle by one step with SMAC action indices ``[B, n_agents]``.

        Args:
            actions: integer action indices, legal under ``self.mask``.
            validate: check ``actions`` first with
                :meth:`~torchrl_marl_attack.envs.battle.Battle.check_actions` against
                the cached mask (raises before anything changes). ``False``: the
                caller has checked (``CombatEnv``) or opted out; illegal actions then
                give undefined results.
        """
        if validate:
            self.battle.check_actions(actions, mask=self.mask)
        self.last_step = self.battle.step(actions, validate=False)
        self._refresh()

    def _find_environment(self) -> Environment | None:
        env = None if self._environment is None else self._environment()
        if env is None:
            env = _calling_environment(self)
            if env is not None:
                self._environment = weakref.ref(env)
        return env

    def _continuous_actions(self) -> bool:
        """The action form of the VMAS Environment driving this scenario (continuous if unknown)."""
        env = self._find_environment()
        return True if env is None else bool(env.continuous_actions)

    def _read_actions(self, u: torch.Tensor) -> torch.Tensor:
        """The allies' VMAS actions ``u`` ``[B, n_agents]`` back as SMAC action indices (long).

        Continuous form: ``u`` is the index itself. Discrete form: VMAS maps index
        ``k`` of ``Discrete(n)`` to ``u = 2 u_range p / (n - 1) - u_range`` where
        ``p`` is ``k`` with 0 moved to the middle (``n // 2``) for odd ``n``; this
        inverts it. Raises ``ValueError`` for a NaN, a non-integral or an
        out-of-range index, naming the battle, the agent and the value.
        """
        n = self.battle.n_actions
        if self._continuous_actions():
            index = u
        else:
            u_range = float(n - 1)  # the agents' u_range (u_multiplier is 1)
            p = ((u + u_range) * ((n - 1) / (2 * u_range))).round()
            if n % 2:
                middle = n // 2
                p = torch.where(p == middle, 0.0, torch.where((p >= 0) & (p < middle), p + 1, p))
            index = p
        nan = index.isnan()
        integral = index == index.round()
        in_range = (index >= 0) & (index <= n - 1)
        if not (integral & in_range).all():  # one synchronisation when all is well (NaN fails both)
            for bad, problem in (
                (nan, "is not a number"),
                (~nan & ~integral, "is not an integer action index"),
                (~nan & ~in_range, "is out of range"),
            ):
                if bad.any():
                    e, i = bad.nonzero()[0].tolist()
                    name = self.world.policy_agents[i].name
                    raise ValueError(f"action {_format_value(float(index[e, i]))} of agent {i} ({name}) in battle {e} "
                                     f"{problem}; valid: 0..{n - 1} (legal ones where info['action_mask'] is 1)")
        return index.long()

    def _refresh(self) -> None:
        """Recomputes the cached observations, masks and state of every battle."""
        b = self.battle
        self.mask, self.obs, self.state = features(b, self.last_action_obs, self.agent_id_obs)
        self._sync_vmas_positions()

    def _sync_vmas_positions(self) -> None:
        """Mirrors unit positions into the VMAS entities (VMAS worlds are centred on 0)."""
        b = self.battle
        for u, agent in enumerate(self.world.agents):
            agent.state.pos = b.pos[:, u] - b.field_size / 2

    # ------------------------------------------------------------- VMAS queries
    def observation(self, agent: Agent) -> torch.Tensor:
        return self.obs[:, self.world.policy_agents.index(agent)]

    def reward(self, agent: Agent) -> torch.Tensor:
        if not self.last_step:
            return torch.zeros(self.battle.batch_size, device=self.battle.device)
        return self.last_step["reward"]

    def done(self) -> torch.Tensor:
        return self.battle.finished.clone()

    def info(self, agent: Agent) -> dict[str, torch.Tensor]:
        i = self.world.policy_agents.index(agent)
        return {
            "action_mask": self.mask[:, i].float(),
            "state": self.state,
            "won": self.battle.won.float(),
        }
