"""Any TorchRL / tensordict policy module as a team: value-based, policy-based, recurrent.

:class:`TorchRLTeam` wraps the module a user trained with TorchRL's own pieces, unchanged:

* value-based: a module that writes ``(group, "action_value")``, e.g. ``MultiAgentMLP`` +
  ``QValueModule`` trained by ``QMixerLoss`` (TorchRL's ``sota-implementations/multiagent/qmix_vdn.py``);
* policy-based: a ``ProbabilisticActor`` over categorical ``(group, "logits")`` trained by
  ``ClipPPOLoss`` (``mappo_ippo.py``); its deterministic action is the mode (the highest logit);
* recurrent: TorchRL's ``GRUModule`` / ``LSTMModule`` anywhere in the module; their state is
  carried in the TensorDict by a ``TensorDictPrimer`` with the group's agent shape (built from the
  modules, or given as ``primers=``) and reset by TorchRL's ``InitTracker`` (``"is_init"``).

The scores are read where the module writes them (``score_key``, found among its ``out_keys``:
``(group, "action_value")``, else ``(group, "logits")``); the greedy action is TorchRL's
``QValueModule`` over them and the env's legal-action mask. Only the part of the module up to
the last submodule that writes the scores runs (a trailing ``QValueModule``, exploration module or
distribution is not needed). The crafters reach an agent's scores through autograd
(:meth:`TorchRLTeam.q_function`); where the score part is one shared per-agent ``nn.Sequential``
of Linear / ReLU / Tanh layers (TorchRL's ``MLP`` is one), its analytic Jacobian.

Example (an untrained VDN-style team on VMAS navigation, attacked with d-JSMA + LW)::

    >>> import torch
    >>> from tensordict.nn import TensorDictModule, TensorDictSequential
    >>> from torchrl.modules import MLP, QValueModule
    >>> from torchrl_marl_attack.teams import TorchRLTeam
    >>> from torchrl_marl_attack.envs.tasks import make_task_env
    >>> env = make_task_env("vmas:navigation", num_envs=4, seed=0, max_steps=10, n_agents=2)
    >>> net = TensorDictModule(MLP(in_features=env.layout.size, out_features=env.n_actions, num_cells=[32]),
    ...                        in_keys=[("agents", "observation")], out_keys=[("agents", "action_value")])
    >>> policy = TensorDictSequential(net, QValueModule(action_space="categorical",
    ...     action_value_key=("agents", "action_value"), out_keys=[("agents", "action"),
    ...     ("agents", "action_value"), ("agents", "chosen_action_value")]))
    >>> team = TorchRLTeam(policy, task={"name": "vmas:navigation", "max_steps": 10, "kwargs": {"n_agents": 2}})
    >>> team.check_env(env)
    >>> team.n_agents, team.n_actions, team.score_key
    (2, 9, ('agents', 'action_value'))
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torchrl.data import Composite, Unbounded
from torchrl.envs import InitTracker, TensorDictPrimer
from torchrl.modules import GRUModule, LSTMModule, QValueModule

from torchrl_marl_attack.teams.protocol import (GROUP, EnvSizedTeam, TeamMismatchError,
                                                state_fingerprint)

__all__ = ["TorchRLTeam", "score_part"]


def _key(k):
    return (k,) if isinstance(k, str) else tuple(k)


def score_part(module: TensorDictModuleBase, score_key) -> TensorDictModuleBase:
    """The part of ``module`` that computes ``score_key``: a ``TensorDictSequential`` cut after the last
    submodule that writes it without reading it (recursively into nested sequences); the module itself where it cannot be cut.

        >>> from tensordict.nn import TensorDictModule, TensorDictSequential
        >>> from torchrl.modules import QValueModule
        >>> net = TensorDictModule(torch.nn.Linear(3, 2), in_keys=["obs"], out_keys=["action_value"])
        >>> part = score_part(TensorDictSequential(net, QValueModule(action_space="categorical")), "action_value")
        >>> part is net
        True
    """
    key = _key(score_key)
    if not isinstance(module, TensorDictSequential):
        return module
    subs = list(module.module)
    # the producer: writes the scores without reading them (QValueModule reads and rewrites them, masked)
    last = max((i for i, m in enumerate(subs) if key in [_key(k) for k in m.out_keys]
                and key not in [_key(k) for k in m.in_keys]), default=None)
    if last is None:
        return module
    head = score_part(subs[last], key)
    kept = subs[:last] + [head]
    if len(kept) == len(subs) and head is subs[last]:
        return module
    return kept[0] if len(kept) == 1 else TensorDictSequential(*kept)


def _rnn_modules(module: torch.nn.Module) -> list:
    return [m for m in module.modules() if isinstance(m, (GRUModule, LSTMModule))]


class TorchRLTeam(EnvSizedTeam):
    """A TorchRL / tensordict policy module as a team (see the module docstring).

    Args:
        module: the policy module (a ``TensorDictModuleBase``), used as it is: nothing of it changes.
        score_key: where it writes its scores over the actions (default: ``(group, "action_value")``
            or ``(group, "logits")``, whichever its ``out_keys`` have).
        group: the agents' group (``"agents"``).
        obs_key, mask_key: the observations it reads and the env's legal-action mask
            (``(group, "observation")``, ``(group, "action_mask")``).
        mixer: the team's mixer (TorchRL's ``QMixer`` / ``VDNMixer``, or a TensorDict module around one)
            where it was trained with one: QMIX Worst reads it.
        primers: the ``TensorDictPrimer`` (or a list of them) of its recurrent state; default: one
            built from its ``GRUModule`` / ``LSTMModule`` with the group's agent shape.
        task: the task it plays, as :func:`~torchrl_marl_attack.envs.make_task_env` takes it: a name or
            ``{"name", "max_steps", "kwargs"}``.
        label: how summaries name it.
        n_agents, n_actions: the sizes (default: read from the env by :meth:`check_env`).
    """

    def __init__(self, module: TensorDictModuleBase, *, score_key=None, group: str = GROUP, obs_key=None,
                 mask_key=None, mixer=None, primers=None, task=None, label: str | None = None,
                 n_agents: int | None = None, n_actions: int | None = None):
        if not isinstance(module, TensorDictModuleBase):
            raise TypeError(f"module must be a TensorDict module (tensordict.nn.TensorDictModuleBase: a "
                            f"TensorDictModule, TensorDictSequential, ProbabilisticActor, ...), got "
                            f"{type(module).__name__}")
        self.module, self.group = module, group
        self.obs_key = _key(obs_key) if obs_key is not None else (group, "observation")
        self.mask_key = _key(mask_key) if mask_key is not None else (group, "action_mask")
        out_keys = [_key(k) for k in module.out_keys]
        if score_key is None:
            found = [k for k in ((group, "action_value"), (group, "logits")) if k in out_keys]
            if not found:
                raise TeamMismatchError(f"the module writes none of {[(group, 'action_value'), (group, 'logits')]} "
                                        f"(its out_keys: {out_keys}); name its scores over the actions with "
                                        f"score_key=...")
            score_key = found[0]
        score_key = _key(score_key)
        if score_key not in out_keys:
            raise TeamMismatchError(f"score_key {score_key} is not written by the module; its out_keys: {out_keys}")
        self.score_key = score_key
        self.scores = score_part(module, score_key)
        self.kind = "value" if score_key[-1] == "action_value" else "policy"
        self.mixer = mixer
        self._primers = primers
        self._rnns = _rnn_modules(module)
        self.task = task
        self.metadata = self._metadata(task)
        self.label = label or f"torchrl:{type(module).__name__}"
        self._n_agents, self._n_actions = n_agents, n_actions
        self._jacobian_net = self._shared_sequential()
        self._agent_nets: dict[int, torch.nn.Module | None] = {}

    @staticmethod
    def _metadata(task) -> dict:
        if task is None:
            return {}
        if isinstance(task, str):
            task = {"name": task}
        if not isinstance(task, dict) or not isinstance(task.get("name"), str):
            raise ValueError(f"task must be a task name or {{'name', 'max_steps', 'kwargs'}}, got {task!r}")
        unknown = set(task) - {"name", "max_steps", "kwargs"}
        if unknown:
            raise ValueError(f"task has unknown field(s) {sorted(unknown)}; valid: ['name', 'max_steps', 'kwargs']")
        from torchrl_marl_attack.envs.tasks import _family

        family, rest = _family(task["name"])
        if family == "combat":
            return {"map": rest}
        return {"map": task["name"], "task": {"name": task["name"], "max_steps": task.get("max_steps"),
                                              "kwargs": dict(task.get("kwargs") or {})}}

    @property
    def recurrent(self) -> bool:
        return bool(self._rnns) or self._primers is not None

    def modules(self) -> list[torch.nn.Module]:
        return [m for m in (self.module, self.mixer) if isinstance(m, torch.nn.Module)]


    def fingerprint(self) -> str:
        return state_fingerprint(self.module, self.mixer if isinstance(self.mixer, torch.nn.Module) else None)

    # ---- acting
    def policy(self) -> TensorDictSequential:
        """The score part, then TorchRL's ``QValueModule``: the greedy legal action, the scores (masked) at
        ``(group, "action_value")`` and the chosen score."""
        group = self.group
        value_key = (group, "action_value")
        greedy = QValueModule(action_space="categorical", action_value_key=value_key, action_mask_key=self.mask_key,
                              out_keys=[(group, "action"), value_key, (group, "chosen_action_value")])
        if self.score_key == value_key:
            return TensorDictSequential(self.scores, greedy)
        copy = TensorDictModule(torch.clone, in_keys=[self.score_key], out_keys=[value_key])  # logits as the scores
        return TensorDictSequential(self.scores, copy, greedy)

    def env_transforms(self) -> list:
        transforms = [InitTracker()]
        primers = self._primers
        if primers is None and self._rnns:
            primers = self._make_primer()
        if primers is not None:
            transforms += list(primers) if isinstance(primers, (list, tuple)) else [primers]
        return transforms

    def _make_primer(self) -> TensorDictPrimer:
        """One primer of every recurrent state of the module's GRU / LSTM modules: under the group, with the
        agent shape (what TorchRL's ``make_tensordict_primer`` gives for a single agent, per agent)."""
        specs = {}
        for rnn in self._rnns:
            core = getattr(rnn, "gru", None) or getattr(rnn, "lstm")
            shape = (core.num_layers * (2 if core.bidirectional else 1), core.hidden_size)
            for key in [_key(k) for k in rnn.in_keys[1:] if _key(k) != ("is_init",)]:
                # a key of one name: the module runs on the group's sub-TensorDict (its agents a batch dim)
                specs[key if len(key) > 1 else (self.group, *key)] = shape
        inner, outer = {}, {}
        for key, shape in specs.items():
            if key[0] == self.group and len(key) == 2:
                inner[key[1]] = Unbounded(shape=(self.n_agents, *shape))
            else:
                raise TeamMismatchError(f"recurrent state {key} is not a key of group {self.group!r}: give the "
                                        f"team's primers=... (a TensorDictPrimer of its state)")
        outer[self.group] = Composite(inner, shape=(self.n_agents,))
        return TensorDictPrimer(Composite(outer), reset_key="_reset", expand_specs=True)

    # ---- the crafters' view
    def _shared_sequential(self):
        """The per-agent ``nn.Sequential`` of the score part where it is one shared network of Linear / ReLU /
        Tanh layers reading only the observations (its analytic Jacobian serves the crafters), else None."""
        from torchrl_marl_attack.attacks.crafters import has_sequential_jacobian

        part = self.scores
        if isinstance(part, TensorDictSequential) and len(part.module) == 1:
            part = part.module[0]
        if (type(part) is TensorDictModule and [_key(k) for k in part.in_keys] == [self.obs_key]
                and [_key(k) for k in part.out_keys] == [self.score_key] and has_sequential_jacobian(part.module)):
            return part.module
        return None

    def _agent_network(self, agent: int):
        """``agent``'s own network where the score part is one decentralised TorchRL ``MultiAgentMLP``
        (``centralised=False``: each agent's scores read its own observation only; shared or per-agent
        parameters) of Linear / ReLU / Tanh layers: an ``nn.Sequential`` with that agent's parameters, whose
        analytic Jacobian serves the crafters. None otherwise (the autograd path)."""
        if agent in self._agent_nets:
            return self._agent_nets[agent]
        import copy

        from torchrl.modules import MultiAgentMLP

        from torchrl_marl_attack.attacks.crafters import has_sequential_jacobian

        net, part = None, self.scores
        if isinstance(part, TensorDictSequential) and len(part.module) == 1:
            part = part.module[0]
        mlp = getattr(part, "module", None)
        if (type(part) is TensorDictModule and isinstance(mlp, MultiAgentMLP) and not mlp.centralized
                and [_key(k) for k in part.in_keys] == [self.obs_key]
                and [_key(k) for k in part.out_keys] == [self.score_key]):
            candidate = copy.deepcopy(mlp._empty_net)
            (mlp.params if mlp.share_params else mlp.params[agent]).to_module(candidate, preserve_module_state=False)
            net = candidate if has_sequential_jacobian(candidate) else None
        self._agent_nets[agent] = net
        return net

    def q_function(self, tensordict: TensorDictBase, agent: int):
        """``q_fn(x, index)``: ``agent``'s scores for candidate observations ``x`` [M, obs] in the battles
        ``index`` [M] of ``tensordict`` (its recurrent state and every other input as they are, constants);
        the score part runs on those battles with ``agent``'s observation replaced by ``x``. Differentiable
        in ``x`` through autograd; where the score part is one shared ``nn.Sequential`` or a decentralised
        ``MultiAgentMLP`` (:meth:`_agent_network`), the agent's own network with its analytic Jacobian
        (``q_fn.jacobian``)."""
        from torchrl_marl_attack.attacks.crafters import compiled_sequential_jacobian, sequential_jacobian

        net = self._jacobian_net if self._jacobian_net is not None else self._agent_network(agent)
        if net is not None:
            def q_fn(x, index):
                return net(x)

            q_fn.jacobian = lambda x, index, weights=None: sequential_jacobian(net, x, weights)
            q_fn.compiled_jacobian = lambda x, index, weights=None: compiled_sequential_jacobian(net, x, weights)
            return q_fn
        keys = [_key(k) for k in self.scores.in_keys]
        present = set(_key(k) for k in tensordict.keys(True, True))
        base = tensordict.select(*[k for k in keys if k in present]).detach()
        scores, obs_key, score_key = self.scores, self.obs_key, self.score_key

        def q_fn(x, index):
            sub = base[index]
            obs = sub.get(obs_key)
            obs = torch.cat([obs[:, :agent], x[:, None].to(obs.dtype), obs[:, agent + 1:]], dim=1)
            sub.set(obs_key, obs)
            return scores(sub).get(score_key)[:, agent]

        return q_fn

    # ---- checks
    def check_env(self, env) -> None:
        """Reads the sizes from ``env`` and runs the policy once on its (zero) specs: a key the module
        lacks, scores of another shape than the env's actions, a recurrent state it cannot carry are
        refused here, by name, before any battle."""
        obs_spec = env.observation_spec
        keys = set(_key(k) for k in obs_spec.keys(True, True))
        if self.obs_key not in keys:
            raise TeamMismatchError(f"the env has no {self.obs_key} (group {self.group!r}); its observation keys: "
                                    f"{sorted(map(str, keys))}")
        n_agents, obs_dim = obs_spec[self.obs_key].shape[-2:]
        action_spec = env.full_action_spec[(self.group, "action")]
        n_actions = getattr(getattr(action_spec, "space", None), "n", None)
        if n_actions is None:
            raise TeamMismatchError(f"the env's action {(self.group, 'action')} is {type(action_spec).__name__}; "
                                    f"a TorchRLTeam plays one discrete action per agent (continuous actions: "
                                    f"teams.ContinuousTeam)")
        for name, given, found in (("n_agents", self._n_agents, n_agents), ("n_actions", self._n_actions, n_actions)):
            if given is not None and given != found:
                raise TeamMismatchError(f"the team has {name}={given}, the env {int(found)}")
        self._n_agents, self._n_actions = int(n_agents), int(n_actions)
        wrapped = self.wrap_env(env)
        td = wrapped.fake_tensordict()[..., :1].reshape(-1) if wrapped.batch_size else wrapped.fake_tensordict()
        td = td.exclude("next")
        available = set(_key(k) for k in td.keys(True, True))
        missing = [k for k in (_key(k) for k in self.scores.in_keys) if k not in available]
        if missing:
            raise TeamMismatchError(f"the module reads {missing}, which the env does not give; the env gives "
                                    f"{sorted(map(str, available))}" + (" (a recurrent state: pass primers=...)"
                                                                        if any("next" not in k for k in missing) else ""))
        with torch.no_grad():
            try:
                out = self.scores(td.clone())
            except Exception as err:  # the user's module failed on the env's data: say where
                raise TeamMismatchError(f"the module failed on the env's observations "
                                        f"({type(err).__name__}: {err})") from err
        scores = out.get(self.score_key, None)
        expected = (*td.batch_size, self._n_agents, self._n_actions)
        if scores is None or tuple(scores.shape) != expected:
            raise TeamMismatchError(f"the module's {self.score_key} has shape "
                                    f"{None if scores is None else tuple(scores.shape)}, the env's actions need "
                                    f"{expected} ([batch, n_agents={self._n_agents}, n_actions={self._n_actions}])")
        self.differentiable_checked = self._check_differentiable(td)

    def _check_differentiable(self, td) -> bool:
        x = td.get(self.obs_key)[:, 0].clone().requires_grad_(True)
        with torch.enable_grad():
            q = self.q_function(td, 0)(x, torch.zeros(x.shape[0], dtype=torch.long))
        return bool(q.requires_grad)

    @property
    def differentiable(self) -> bool:
        return bool(getattr(self, "differentiable_checked", True))
