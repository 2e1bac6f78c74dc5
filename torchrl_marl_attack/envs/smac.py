"""SMAC / SMACv2 through TorchRL's ``SMACv2Env``, in the team key layout (``make_task_env("smacv2:2s3z")``).

For users who have StarCraft II (and ``pip install git+https://github.com/oxwhirl/smacv2``): the game's
own battle, where a pymarl / EPyMARL team was trained, instead of this project's re-implementation.
TorchRL's ``SMACv2Env`` writes, per env (its ``_make_specs``): ``("agents", "observation")`` float
``[n_agents, obs]`` in [-1, 1] (SMAC's ``get_obs``, without the last action and the agent id),
``("agents", "action_mask")`` bool ``[n_agents, n_actions]``, ``"state"`` float ``[state]``,
``("info", "battle_won" | "episode_limit")`` bool scalars, ``("info", "dead_allies" | "dead_enemies")``
long scalars, ``"reward"`` ``[1]`` (the team reward) and ``"done"`` ``[1]``; the action is
``("agents", "action")`` long ``[n_agents]`` with ``categorical_actions=True``.

:class:`SMACView` turns that into the layout :class:`~torchrl_marl_attack.envs.CombatEnv` has:
``"battle_won"`` ``[*B, 1]`` from the info, and the observation as pymarl feeds its agents: SMAC's
observation, then the last action one-hot (zeros at a battle's first step, the action taken after) and
the agent id one-hot (``obs_last_action`` / ``obs_agent_id``, default both, the layout of the
shipped team and of the battle). On a map this project also has (2s3z, 3s5z, ...), the features are
named by the battle's :class:`~torchrl_marl_attack.envs.ObservationLayout` (so the crafters perturb
SMAC's continuous features only); elsewhere (SMACv2's ``protoss_5_vs_5`` and the other generated maps)
every feature counts as continuous.

The user with the game runs the paper's cells on the game's 2s3z with a pymarl team::

    tma robustness 'team={format: pymarl, agent: agent.th, mixer: mixer.th, config: config.json, task: smacv2:2s3z}'

There is no game binary here: ``tests/test_smac.py`` checks :class:`SMACView` against an env with the
specs of TorchRL's ``SMACv2Env`` source, recorded above.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Categorical, Composite
from torchrl.envs import SerialEnv, Transform

__all__ = ["SMACView", "make_smacv2_env", "SMACV2_INSTALL"]

GROUP = "agents"
SMACV2_INSTALL = ("SMACv2 needs StarCraft II (SC2PATH) and 'pip install git+https://github.com/oxwhirl/smacv2'; "
                  "TorchRL's SMACv2Env runs it")


class SMACView(Transform):
    """TorchRL's ``SMACv2Env`` in the team key layout (see the module docstring).

    Why a transform of ours: TorchRL has none that appends pymarl's last-action / agent-id inputs or moves
    ``("info", "battle_won")`` where the evaluation reads a win.
    """

    def __init__(self, n_agents: int, n_actions: int, obs_last_action: bool = True, obs_agent_id: bool = True):
        super().__init__(in_keys=[], out_keys=[])
        self.n_agents, self.n_actions = n_agents, n_actions
        self.obs_last_action, self.obs_agent_id = obs_last_action, obs_agent_id

    def _inputs(self, obs: torch.Tensor, last: torch.Tensor | None) -> torch.Tensor:
        parts = [obs]
        if self.obs_last_action:
            parts.append(torch.zeros(*obs.shape[:-1], self.n_actions, dtype=obs.dtype, device=obs.device)
                         if last is None else torch.nn.functional.one_hot(last, self.n_actions).to(obs.dtype))
        if self.obs_agent_id:
            eye = torch.eye(self.n_agents, dtype=obs.dtype, device=obs.device)
            parts.append(eye.expand(*obs.shape[:-2], self.n_agents, self.n_agents))
        return torch.cat(parts, dim=-1)

    def _won(self, td: TensorDictBase) -> torch.Tensor:
        won = td.get(("info", "battle_won"), None)
        if won is None:
            return torch.zeros(*td.batch_size, 1, dtype=torch.bool, device=td.device)
        return won.reshape(*td.batch_size, 1).bool()

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        key = (GROUP, "observation")
        tensordict_reset.set(key, self._inputs(tensordict_reset.get(key), None))
        tensordict_reset.set("battle_won", self._won(tensordict_reset))
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        key = (GROUP, "observation")
        action = tensordict.get((GROUP, "action"))
        next_tensordict.set(key, self._inputs(next_tensordict.get(key), action.long()))
        next_tensordict.set("battle_won", self._won(next_tensordict))
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        obs = observation_spec[GROUP, "observation"]
        extra = self.n_actions * self.obs_last_action + self.n_agents * self.obs_agent_id
        shape = (*obs.shape[:-1], obs.shape[-1] + extra)
        observation_spec[GROUP, "observation"] = Bounded(low=-1.0, high=1.0, shape=shape, device=obs.device,
                                                         dtype=obs.dtype)
        batch = observation_spec.shape
        observation_spec["battle_won"] = Categorical(2, shape=(*batch, 1), dtype=torch.bool, device=obs.device)
        return observation_spec


def make_smacv2_env(map_name: str, num_envs: int = 1, device="cpu", seed: int | None = None,
                    obs_last_action: bool = True, obs_agent_id: bool = True, env_factory=None, **kwargs):
    """``num_envs`` SMAC / SMACv2 battles of ``map_name`` (TorchRL's ``SMACv2Env``, ``categorical_actions``) in a
    ``SerialEnv``, in the team key layout (:class:`SMACView`); env ``i`` seeded ``seed + i``.

    ``env_factory(i)`` builds env ``i`` instead (the tests' stand-in with ``SMACv2Env``'s specs);
    ``kwargs`` go to ``SMACv2Env`` (``capability_config`` for SMACv2's generated maps).
    """
    from torchrl_marl_attack.envs.tasks import TaskEnv, TaskInfo

    if env_factory is None:
        import importlib.util

        if importlib.util.find_spec("smacv2") is None:
            raise ImportError(f"task 'smacv2:{map_name}': {SMACV2_INSTALL}")
        from torchrl.envs.libs.smacv2 import SMACv2Env

        def env_factory(i):
            return SMACv2Env(map_name=map_name, categorical_actions=True, seed=None if seed is None else seed + i,
                             **kwargs)

    factories = [lambda i=i: env_factory(i) for i in range(num_envs)]
    first = factories[0]()
    n_agents, obs_dim = first.observation_spec[GROUP, "observation"].shape[-2:]
    action = first.full_action_spec[GROUP, "action"]
    if not isinstance(action, Categorical):
        raise ValueError(f"smacv2:{map_name}: the env's actions are {type(action).__name__}; build SMACv2Env with "
                         f"categorical_actions=True")
    n_actions = int(action.space.n)
    state_dim = int(first.observation_spec["state"].shape[-1])
    limit = getattr(getattr(first, "_env", None), "episode_limit", None) or getattr(first, "episode_limit", None)
    if limit is None:
        raise ValueError(f"smacv2:{map_name}: the env names no episode_limit")
    first.close()
    base = SerialEnv(num_envs, factories, device=device)
    view = SMACView(int(n_agents), n_actions, obs_last_action, obs_agent_id)
    size = int(obs_dim) + n_actions * obs_last_action + int(n_agents) * obs_agent_id
    task = TaskInfo(name=f"smacv2:{map_name}", n_agents=int(n_agents), n_actions=n_actions, obs_dim=size,
                    state_dim=state_dim, episode_limit=int(limit), has_win=True, noop_means_dead=True)
    env = TaskEnv(base, view, task)
    env.__dict__["_layout"] = _battle_layout(map_name, size, obs_last_action, obs_agent_id)
    return env


def _battle_layout(map_name: str, size: int, obs_last_action: bool, obs_agent_id: bool):
    """The battle's names of SMAC's features on a map this project has, where its size is the env's; else None
    (every feature continuous)."""
    from torchrl_marl_attack.envs.maps import MAPS

    if map_name not in MAPS:
        return None
    from torchrl_marl_attack.envs.torchrl_env import make_env

    layout = make_env(map_name, num_envs=1, seed=0, last_action_obs=obs_last_action, agent_id_obs=obs_agent_id).layout
    return layout if layout.size == size else None
