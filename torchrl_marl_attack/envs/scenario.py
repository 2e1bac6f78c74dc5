"""The SMAC-like combat battle as a VMAS scenario.

:class:`CombatScenario` is a regular ``vmas`` ``BaseScenario``: one VMAS agent per
unit (allies are policy agents, enemies are scripted agents with an
``action_script``, so they stay out of the policy group), batched over every
environment, with the battle rules of :mod:`torchrl_marl_attack.envs.battle`
resolved in ``post_step``. It works with plain VMAS::

    >>> import torch, vmas
    >>> from torchrl_marl_attack.envs.scenario import CombatScenario
    >>> env = vmas.make_env(CombatScenario(), num_envs=4, continuous_actions=True,
    ...                     map_name="3m", seed=0)
    >>> obs = env.reset()
    >>> stop = [torch.ones(4, 1) for _ in env.agents]   # action index 1 = stop
    >>> obs, rews, dones, infos = env.step(stop)
    >>> obs[0].shape
    torch.Size([4, 42])

VMAS has no discrete "attack unit k" action: each ally's action is one number, the
SMAC action index, passed as a continuous action in ``[0, n_actions - 1]`` and read
back here. TorchRL users should use :func:`torchrl_marl_attack.make_env`, which adds
a categorical action spec with a mask, a vectorised reset and SMAC's truncation.
"""

from __future__ import annotations

import torch
from vmas.simulator.core import Agent, Sphere, World
from vmas.simulator.dynamics.common import Dynamics
from vmas.simulator.scenario import BaseScenario

from torchrl_marl_attack.envs.battle import Battle, BattleConfig
from torchrl_marl_attack.envs.observations import ObservationLayout, global_state, observe

__all__ = ["CombatScenario", "CombatWorld"]


class CombatWorld(World):
    """A VMAS world whose units move by the battle's kinematic rules.

    StarCraft units move at a fixed speed along their orders rather than under
    forces, so VMAS's force integration is replaced by nothing here: positions are
    written by the battle in ``post_step`` (and mirrored into the entity states).
    """

    def step(self):  # noqa: D102 - see class docstring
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

    Scenario kwargs (pass them to ``vmas.make_env`` or ``make_env``):
        map_name: registered map, default ``"2s3z"``.
        last_action_obs: append the agent's last action one-hot (default True).
        agent_id_obs: append the agent id one-hot (default True).
        scripted_allies: the allies follow the scripted AI too (mirror match).
        absent_agents: allies that start every battle dead (diagnostic).
        enemy_ai: the scripted AI's targeting, ``"sticky"`` (default), ``"nearest"`` or ``"focus"``.
        seed: seed of the battle's start-position generator.
    """

    def make_world(self, batch_dim: int, device: torch.device, **kwargs) -> World:
        map_name = kwargs.pop("map_name", "2s3z")
        self.last_action_obs = kwargs.pop("last_action_obs", True)
        self.agent_id_obs = kwargs.pop("agent_id_obs", True)
        config = BattleConfig(scripted_allies=kwargs.pop("scripted_allies", False),
                              absent_agents=tuple(kwargs.pop("absent_agents", ())),
                              enemy_ai=kwargs.pop("enemy_ai", "sticky"))
        seed = kwargs.pop("seed", None)
        if seed is None:
            # inside VMAS's seeded RNG context, so vmas.make_env(seed=...) is reproducible
            seed = int(torch.randint(0, 2**62, (1,)))
        if kwargs:
            raise TypeError(f"CombatScenario got unknown arguments {sorted(kwargs)}; valid: "
                            "map_name, last_action_obs, agent_id_obs, scripted_allies, absent_agents, enemy_ai, seed")
        self.battle = Battle(map_name, batch_size=batch_dim, device=device, config=config, seed=seed)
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
                color=(0.2, 0.4, 0.9) if ally else (0.9, 0.3, 0.2),
                action_script=None if ally else _no_script,
                dynamics=SmacOrderDynamics(),
            )
            world.add_agent(agent)
        self._pending = torch.zeros(batch_dim, b.n_agents, dtype=torch.long, device=device)
        self.last_step: dict[str, torch.Tensor] = {}
        return world

    # ------------------------------------------------------------- resets
    def reset_world_at(self, env_index: int | None = None) -> None:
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
        sub_mask = view.action_mask(dist)
        self.obs = self.obs.index_put((index,), observe(view, self.last_action_obs, self.agent_id_obs, dist, sub_mask))
        self.mask = self.mask.index_put((index,), sub_mask)
        self.state = self.state.index_put((index,), global_state(view))
        b._distance_cache = (b.pos, b.pos._version, before.index_put((index,), dist))
        self._sync_vmas_positions()

    # ------------------------------------------------------------- stepping
    def process_action(self, agent: Agent) -> None:
        if agent.action_script is not None:
            return
        i = self.world.policy_agents.index(agent)
        self._pending[:, i] = agent.action.u[:, 0].round().long()

    def post_step(self) -> None:
        self.last_step = self.battle.step(self._pending)
        self._refresh()

    def _refresh(self) -> None:
        """Recomputes the cached observations, masks and state of every battle."""
        b = self.battle
        dist = b.distances()
        self.mask = b.action_mask(dist)
        self.obs = observe(b, self.last_action_obs, self.agent_id_obs, dist=dist, mask=self.mask)
        self.state = global_state(b)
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
