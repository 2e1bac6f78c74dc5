"""A continuous-action team: any TorchRL actor whose action is a vector in a box (VMAS's native form).

TorchRL's flagship multi-agent example (``sota-implementations/multiagent/mappo_ippo.py``) trains a
MAPPO team on VMAS with a ``TanhNormal`` ``ProbabilisticActor``; :class:`ContinuousTeam` takes such a
module as it is. Its deterministic policy is the module under TorchRL's
``ExplorationType.DETERMINISTIC`` (the ``TanhNormal``'s deterministic sample, ``tanh`` of the location
scaled to the bounds; a deterministic actor as it is); :meth:`ContinuousTeam.action_function` is the
attacks' view of one agent, ``a_fn(x, index)``: its deterministic action for candidate observations,
differentiable through autograd. A critic ``Q(s, a)`` (a TensorDict module reading the group's
observations and actions and writing ``critic_key``), where the team was trained with one (MADDPG,
MATD3, ...), lets the attacks pick the critic's worst action; MAPPO's critic is ``V(s)``, which does
not read actions, so it is not one.

The discrete-action pieces (the target policies over action scores, the crafters of
:mod:`torchrl_marl_attack.attacks.crafters`, QMIX Worst) do not apply; the continuous ones are in
:mod:`torchrl_marl_attack.attacks.continuous`.

    >>> import torch
    >>> from tensordict.nn import TensorDictModule, NormalParamExtractor
    >>> from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
    >>> from torchrl_marl_attack.envs.tasks import make_task_env
    >>> task = {"name": "vmas:navigation", "max_steps": 10, "kwargs": {"n_agents": 2, "continuous_actions": True}}
    >>> env = make_task_env(task["name"], num_envs=2, seed=0, max_steps=10, **task["kwargs"])
    >>> net = TensorDictModule(torch.nn.Sequential(MultiAgentMLP(env.layout.size, 4, n_agents=2, centralised=False,
    ...     share_params=True, depth=1, num_cells=16), NormalParamExtractor()), in_keys=[("agents", "observation")],
    ...     out_keys=[("agents", "loc"), ("agents", "scale")])
    >>> actor = ProbabilisticActor(net, in_keys=[("agents", "loc"), ("agents", "scale")], out_keys=[("agents", "action")],
    ...     distribution_class=TanhNormal, distribution_kwargs={"low": -1.0, "high": 1.0})
    >>> team = ContinuousTeam(actor, task=task)
    >>> team.check_env(env)
    >>> team.n_agents, team.action_dim, team.low.tolist(), team.high.tolist()
    (2, 2, [-1.0, -1.0], [1.0, 1.0])
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import InitTracker
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_marl_attack.teams.protocol import GROUP, EnvSizedTeam, TeamMismatchError, state_fingerprint

__all__ = ["ContinuousTeam"]


def _key(k):
    return (k,) if isinstance(k, str) else tuple(k)


class _Deterministic(TensorDictModuleBase):
    """``module`` under ``ExplorationType.DETERMINISTIC`` (its in / out keys)."""

    def __init__(self, module):
        super().__init__()
        self.module = module
        self.in_keys, self.out_keys = list(module.in_keys), list(module.out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return self.module(tensordict)


class ContinuousTeam(EnvSizedTeam):
    """A TorchRL actor with continuous actions as a team (see the module docstring).

    Args:
        module: the actor (a ``TensorDictModuleBase`` writing ``action_key``), used as it is.
        task: the task it plays, ``{"name": "vmas:...", "max_steps", "kwargs": {..., "continuous_actions": True}}``.
        group, obs_key, action_key: its keys (``"agents"``, ``(group, "observation")``, ``(group, "action")``).
        critic: a TensorDict module ``Q(s, a)`` reading the group's observations (or ``"state"``) and
            ``action_key`` and writing ``critic_key`` (``[*B, 1]`` or per agent ``[*B, n_agents, 1]``,
            summed over agents), where the team has one; the "critic" target reads it.
        critic_key: where the critic writes its value (``"state_action_value"`` under the group, or at the root).
        label: how summaries name it.
    """

    def __init__(self, module: TensorDictModuleBase, *, task, group: str = GROUP, obs_key=None, action_key=None,
                 critic: TensorDictModuleBase | None = None, critic_key=None, label: str | None = None):
        if not isinstance(module, TensorDictModuleBase):
            raise TypeError(f"module must be a TensorDict module (a ProbabilisticActor, a TensorDictModule, ...), got "
                            f"{type(module).__name__}")
        self.module, self.group = module, group
        self.obs_key = _key(obs_key) if obs_key is not None else (group, "observation")
        self.action_key = _key(action_key) if action_key is not None else (group, "action")
        if self.action_key not in [_key(k) for k in module.out_keys]:
            raise TeamMismatchError(f"the module does not write {self.action_key}; its out_keys: "
                                    f"{[_key(k) for k in module.out_keys]}")
        self.critic, self.critic_key = critic, _key(critic_key) if critic_key is not None else None
        from torchrl_marl_attack.teams.torchrl_team import TorchRLTeam

        self.metadata = TorchRLTeam._metadata(task)
        kwargs = (self.metadata.get("task") or {}).get("kwargs") or {}
        if not kwargs.get("continuous_actions"):
            raise ValueError(f"a ContinuousTeam plays a task made with continuous_actions=True; task {task!r} has "
                             f"discrete actions (use TorchRLTeam there)")
        self.label = label or f"torchrl:{type(module).__name__} (continuous)"
        self._policy = _Deterministic(module)
        self.low = self.high = None

    @property
    def action_dim(self) -> int:
        """The action vector's size (``n_actions``: there is no finite set of actions)."""
        return self.n_actions

    continuous = True

    def modules(self) -> list[torch.nn.Module]:
        return [m for m in (self.module, self.critic) if isinstance(m, torch.nn.Module)]

    def to(self, device):
        super().to(device)
        if self.low is not None:
            self.low, self.high = self.low.to(device), self.high.to(device)
        return self

    def fingerprint(self) -> str:
        return state_fingerprint(self.module, self.critic if isinstance(self.critic, torch.nn.Module) else None)

    # ---- acting
    def policy(self) -> TensorDictModuleBase:
        """The deterministic policy: the module under ``ExplorationType.DETERMINISTIC``."""
        return self._policy

    def env_transforms(self) -> list:
        return [InitTracker()]

    def q_function(self, tensordict, agent: int):
        raise TeamMismatchError(f"team {self.label!r} has continuous actions: no scores over a set of actions for the "
                                f"discrete crafters; attack it with torchrl_marl_attack.attacks.continuous "
                                f"(crafters {list(_crafters())})")

    def action_function(self, tensordict: TensorDictBase, agent: int):
        """``a_fn(x, index)``: ``agent``'s deterministic action [M, dim] for candidate observations ``x`` [M, obs] in
        the battles ``index`` [M] of ``tensordict`` (every other input as it is); differentiable in ``x``."""
        keys = [_key(k) for k in self.module.in_keys]
        present = set(_key(k) for k in tensordict.keys(True, True))
        base = tensordict.select(*[k for k in keys if k in present]).detach()
        obs_key, action_key, policy = self.obs_key, self.action_key, self._policy

        def a_fn(x, index):
            sub = base[index].clone(False)
            obs = sub.get(obs_key)
            sub.set(obs_key, torch.cat([obs[:, :agent], x[:, None].to(obs.dtype), obs[:, agent + 1:]], dim=1))
            return policy(sub).get(action_key)[:, agent]

        return a_fn

    def critic_value(self, tensordict: TensorDictBase, actions: torch.Tensor) -> torch.Tensor:
        """The critic's team value [B] of ``actions`` [B, n_agents, dim] in the states of ``tensordict``."""
        if self.critic is None:
            raise TeamMismatchError(f"the 'critic' target needs the team's Q(s, a) critic; team {self.label!r} has none "
                                    f"(MAPPO's V(s) does not read actions): give critic=..., or choose a target of "
                                    f"['random', 'opposite']")
        td = tensordict.clone(False)
        td.set(self.action_key, actions)
        value = self.critic(td).get(self.critic_key or (self.group, "state_action_value"))
        return value.reshape(value.shape[0], -1).sum(-1)

    # ---- checks
    def check_env(self, env) -> None:
        """Reads the sizes and the action box from ``env`` and runs the policy once on its (zero) specs."""
        from torchrl.data import Bounded

        keys = set(_key(k) for k in env.observation_spec.keys(True, True))
        if self.obs_key not in keys:
            raise TeamMismatchError(f"the env has no {self.obs_key}; its observation keys: {sorted(map(str, keys))}")
        spec = env.full_action_spec[self.action_key]
        if not isinstance(spec, Bounded):
            raise TeamMismatchError(f"the env's action {self.action_key} is {type(spec).__name__}; a ContinuousTeam "
                                    f"plays a box of actions (make the task with continuous_actions=True)")
        n_agents, dim = spec.shape[-2:]
        self._n_agents, self._n_actions = int(n_agents), int(dim)
        low = spec.space.low.reshape(-1, self._n_agents, self._n_actions)[0]
        high = spec.space.high.reshape(-1, self._n_agents, self._n_actions)[0]
        if not (torch.equal(low, low[:1].expand_as(low)) and torch.equal(high, high[:1].expand_as(high))):
            raise TeamMismatchError("the agents' action boxes differ; the continuous attacks need one box for all")
        self.low, self.high = low[0].clone(), high[0].clone()
        td = env.fake_tensordict()
        td = (td[..., :1].reshape(-1) if env.batch_size else td).exclude("next")
        with torch.no_grad():
            try:
                out = self._policy(td.clone())
            except Exception as err:
                raise TeamMismatchError(f"the module failed on the env's observations ({type(err).__name__}: {err})") from err
        action = out.get(self.action_key)
        if tuple(action.shape[-2:]) != (self._n_agents, self._n_actions):
            raise TeamMismatchError(f"the module's {self.action_key} has shape {tuple(action.shape)}, the env's actions "
                                    f"[batch, {self._n_agents}, {self._n_actions}]")


def _crafters():
    from torchrl_marl_attack.attacks.continuous import CONTINUOUS_CRAFTERS

    return CONTINUOUS_CRAFTERS
