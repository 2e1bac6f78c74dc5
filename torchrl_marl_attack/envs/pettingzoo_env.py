"""One battle of the combat scenario as a PettingZoo ``ParallelEnv``.

:class:`CombatParallelEnv` steps a single :class:`~torchrl_marl_attack.envs.battle.Battle`
(``batch_size=1``, CPU) and speaks PettingZoo's parallel API with numpy values:

- agents are the allies, named ``f"{unit_type}_{index}"`` in agent order
  (``"stalker_0", "stalker_1", "zealot_2", "zealot_3", "zealot_4"`` on 2s3z);
- an observation is ``{"observation": float32 [obs_dim], "action_mask": int8 [n_actions]}``,
  the action mask inside the observation as in PettingZoo's classic environments
  (and again in ``infos[agent]["action_mask"]``); the features are those of
  :func:`~torchrl_marl_attack.envs.observations.observe`;
- actions are ``Discrete(n_actions)``: SMAC's no-op, stop, four moves, one attack per enemy;
- every agent live at the start of a step gets the same team reward;
- an ally that dies is terminated on that step and leaves ``env.agents``; when the
  battle ends (a side wiped out: termination; episode limit: truncation) every
  remaining agent gets the flag and ``env.agents`` becomes ``[]``;
- :meth:`CombatParallelEnv.state` is SMAC's global state for centralised critics.

Illegal actions raise by default (``illegal_action="raise"``), as
:class:`~torchrl_marl_attack.envs.torchrl_env.CombatEnv` does: sample under
``observation["action_mask"]``. ``illegal_action="stop"`` instead replaces an action
the mask forbids with *stop* (legal for every live unit) and records it in
``infos[agent]["illegal_action"]``; use it with code that samples the action space
unmasked (``pettingzoo.test.parallel_seed_test``, naive random baselines).

Every live agent (``env.agents``) must act each step: in ``"raise"`` mode a live agent
missing from the action dict raises ``ValueError`` (naming the missing agents); in
``"stop"`` mode it is fed *stop* and flagged with ``infos[agent]["missing_action"] =
True``. Agents that are already dead may be left out.
"""

from __future__ import annotations

import operator

import gymnasium
import numpy as np
import torch
from pettingzoo import ParallelEnv

from torchrl_marl_attack.envs.battle import NO_OP, STOP, Battle, BattleConfig, action_name
from torchrl_marl_attack.envs.maps import MapSpec
from torchrl_marl_attack.envs.observations import ObservationLayout, global_state, observe, state_size

__all__ = ["CombatParallelEnv", "parallel_env"]

_ILLEGAL_ACTION_MODES = ("raise", "stop")


class CombatParallelEnv(ParallelEnv):
    """One SMAC-like battle as a PettingZoo parallel environment.

    Args:
        map_name: a registered map (``"3m"``, ``"8m"``, ``"2s3z"``, ``"3s5z"``, ...) or a
            :class:`~torchrl_marl_attack.envs.maps.MapSpec`.
        seed: seed of the start positions until ``reset(seed=...)`` reseeds (None: 0).
        last_action_obs: append the agent's last action one-hot to its observation.
        agent_id_obs: append the agent id one-hot.
        render_mode: must be None (rendering is not implemented).
        illegal_action: ``"raise"`` (default): an action the mask forbids, or a live
            agent missing from the action dict, raises ``ValueError``; ``"stop"``:
            either is replaced by *stop* (legal for every live unit) and flagged in
            ``infos[agent]["illegal_action"]`` (the refused action) or
            ``infos[agent]["missing_action"]`` (True). Unknown agents, non-integer
            actions and actions outside ``0..n_actions-1`` raise in both modes.
        enemy_ai: the scripted AI's targeting (``"sticky"``, ``"nearest"``, ``"focus"``),
            see :class:`~torchrl_marl_attack.envs.BattleConfig`.

    Every live agent must be in the action dict (see ``illegal_action`` for what
    happens otherwise). An agent that is already dead may be given no-op (its only
    legal action) or left out; it is always fed no-op.

    Example:
        >>> from torchrl_marl_attack.envs.pettingzoo_env import CombatParallelEnv
        >>> env = CombatParallelEnv("2s3z", seed=0)
        >>> obs, infos = env.reset(seed=0)
        >>> env.agents
        ['stalker_0', 'stalker_1', 'zealot_2', 'zealot_3', 'zealot_4']
        >>> obs["stalker_0"]["observation"].shape, env.state().shape
        ((96,), (120,))
        >>> while env.agents:   # random legal actions until the battle ends
        ...     actions = {a: env.action_space(a).sample(mask=obs[a]["action_mask"]) for a in env.agents}
        ...     obs, rewards, terminations, truncations, infos = env.step(actions)
        >>> env.agents
        []
    """

    metadata = {"name": "torchrl_marl_attack_combat_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(
        self,
        map_name: str | MapSpec = "2s3z",
        seed: int | None = None,
        last_action_obs: bool = True,
        agent_id_obs: bool = True,
        render_mode: str | None = None,
        illegal_action: str = "raise",
        enemy_ai: str = "sticky",
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not supported; supported render modes: "
                             f"{self.metadata['render_modes']} (use None)")
        if illegal_action not in _ILLEGAL_ACTION_MODES:
            raise ValueError(f"illegal_action must be one of {_ILLEGAL_ACTION_MODES}, got {illegal_action!r}")
        self.render_mode = render_mode
        self.illegal_action = illegal_action
        self.last_action_obs = last_action_obs
        self.agent_id_obs = agent_id_obs
        self.battle = Battle(map_name, batch_size=1, device="cpu", seed=seed, config=BattleConfig(enemy_ai=enemy_ai))
        self.map = self.battle.map
        self.layout = ObservationLayout.for_battle(self.battle, last_action_obs, agent_id_obs)
        self.n_actions = self.battle.n_actions

        self.possible_agents = [f"{unit}_{i}" for i, unit in enumerate(self.map.allies)]
        self.agent_index = {name: i for i, name in enumerate(self.possible_agents)}
        self.agents: list[str] = []

        n = self.n_actions
        self.observation_spaces = {
            a: gymnasium.spaces.Dict(
                {
                    "observation": gymnasium.spaces.Box(-1.0, 1.0, (self.layout.size,), np.float32),
                    "action_mask": gymnasium.spaces.Box(0, 1, (n,), np.int8),
                }
            )
            for a in self.possible_agents
        }
        self.action_spaces = {a: gymnasium.spaces.Discrete(n) for a in self.possible_agents}
        self.state_space = gymnasium.spaces.Box(-1.0, 1.0, (state_size(self.battle),), np.float32)
        self._mask = np.zeros((self.battle.n_agents, n), dtype=np.int8)

    # ---------------------------------------------------------------- spaces
    def observation_space(self, agent: str) -> gymnasium.spaces.Dict:
        return self.observation_spaces[self._check_agent(agent)]

    def action_space(self, agent: str) -> gymnasium.spaces.Discrete:
        return self.action_spaces[self._check_agent(agent)]

    def _check_agent(self, agent) -> str:
        if agent not in self.agent_index:
            raise ValueError(f"unknown agent {agent!r}; agents of map {self.map.name!r} are {self.possible_agents}")
        return agent

    # ---------------------------------------------------------------- API
    def reset(self, seed: int | None = None, options: dict | None = None):
        """Starts a new battle; ``seed`` reseeds the start positions first."""
        if seed is not None:
            self.battle.seed(seed)
        self.battle.reset()
        self.agents = list(self.possible_agents)
        obs = self._observations(self.agents)
        return obs, self._infos(self.agents, {})

    def step(self, actions: dict):
        """Advances the battle by one step; see the module docstring for the semantics."""
        if not self.agents:
            raise RuntimeError("step() called with no live agents: call reset() first "
                               "(before the first step and after every finished battle)")
        if not isinstance(actions, dict):
            raise TypeError(f"actions must be a dict {{agent name: action}}, got {type(actions).__name__}")
        live = list(self.agents)
        battle_actions, illegal, missing = self._battle_actions(actions)

        # checked above, against the same mask: the battle does not check again
        out = self.battle.step(torch.as_tensor(battle_actions)[None], validate=False)
        terminated, truncated = bool(out["terminated"][0]), bool(out["truncated"][0])
        reward = float(out["reward"][0])
        alive = self.battle.alive[0, : self.battle.n_agents].tolist()

        terminations, truncations = {}, {}
        for a in live:
            dead = not alive[self.agent_index[a]]
            terminations[a] = terminated or dead
            truncations[a] = truncated and not terminations[a]
        obs = self._observations(live)
        infos = self._infos(live, illegal, missing)
        rewards = dict.fromkeys(live, reward)
        self.agents = [a for a in live if not (terminations[a] or truncations[a])]
        return obs, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """SMAC's global state, float32 ``[state_dim]`` (zeros for dead units)."""
        return global_state(self.battle)[0].numpy().astype(np.float32, copy=False)

    def render(self) -> None:
        """Rendering is not implemented; returns None."""
        return None

    def close(self) -> None:
        return None

    # ---------------------------------------------------------------- helpers
    def _battle_actions(self, actions: dict) -> tuple[list[int], dict[str, int], list[str]]:
        """Checks ``actions``: one action per ally (no-op if dead), the illegal ones, the missing live agents."""
        battle_actions = [NO_OP] * self.battle.n_agents
        illegal: dict[str, int] = {}
        for agent, action in actions.items():
            if agent not in self.agent_index:
                raise ValueError(f"action {action!r} given for unknown agent {agent!r}; "
                                 f"agents of map {self.map.name!r} are {self.possible_agents}")
            if isinstance(action, (bool, np.bool_)):
                raise TypeError(f"action of agent {agent!r} must be an integer action index, got {action!r}")
            try:
                a = operator.index(action)
            except TypeError:
                raise TypeError(f"action of agent {agent!r} must be an integer action index, "
                                f"got {action!r} ({type(action).__name__})") from None
            if not 0 <= a < self.n_actions:
                raise ValueError(f"action {a} of agent {agent!r} is out of range; "
                                 f"valid actions are 0..{self.n_actions - 1}")
            i = self.agent_index[agent]
            if not self._mask[i, a]:
                if self.illegal_action == "raise":
                    allowed = np.flatnonzero(self._mask[i]).tolist()
                    described = ", ".join(f"{k} ({self.action_name(k)})" for k in allowed)
                    raise ValueError(f"action {a} ({self.action_name(a)}) of agent {agent!r} is not available; "
                                     f"the action mask allows [{described}]; sample actions under "
                                     "observation['action_mask'] or pass illegal_action='stop'")
                illegal[agent] = a
                # a dead agent's only legal action is no-op; a live one can always stop
                a = STOP if self._mask[i, STOP] else NO_OP
            battle_actions[i] = a
        missing = [a for a in self.agents if a not in actions]
        if missing and self.illegal_action == "raise":
            raise ValueError(f"no action for live agent(s) {missing}; every agent in env.agents "
                             f"({self.agents}) must act each step (dead agents may be left out), "
                             "or pass illegal_action='stop' to have missing agents stop")
        for agent in missing:
            battle_actions[self.agent_index[agent]] = STOP  # legal for every live unit
        return battle_actions, illegal, missing

    def action_name(self, action: int) -> str:
        """Human-readable name of a SMAC action index (``"attack enemy 2"``, ...)."""
        return action_name(action)

    def _observations(self, agents: list[str]) -> dict[str, dict[str, np.ndarray]]:
        b = self.battle
        dist = b.distances()
        obs = observe(b, self.last_action_obs, self.agent_id_obs, dist=dist)[0].numpy().astype(np.float32, copy=False)
        self._mask = b.action_mask(dist)[0].numpy().astype(np.int8)
        return {
            a: {"observation": obs[self.agent_index[a]], "action_mask": self._mask[self.agent_index[a]].copy()}
            for a in agents
        }

    def _infos(self, agents: list[str], illegal: dict[str, int], missing: list[str] = ()) -> dict[str, dict]:
        won = bool(self.battle.won[0])
        infos = {}
        for a in agents:
            info = {"action_mask": self._mask[self.agent_index[a]].copy(), "battle_won": won}
            if a in illegal:
                info["illegal_action"] = illegal[a]
            if a in missing:
                info["missing_action"] = True
            infos[a] = info
        return infos


def parallel_env(map_name: str | MapSpec = "2s3z", **kwargs) -> CombatParallelEnv:
    """PettingZoo-style constructor: ``parallel_env("3m", seed=0)``."""
    return CombatParallelEnv(map_name, **kwargs)
