"""The team protocol: the one thing every attack piece reads of a team.

A team is whatever plays a group of agents in a multi-agent TorchRL env. The attacks, the
evaluation, the grid and the adversary training read it through :class:`TeamProtocol` only:

* :meth:`~TeamProtocol.policy`: the team's greedy (deterministic) policy, a TensorDict module
  that reads the env's output (the group's observations, its action mask, the team's own
  recurrent state) and writes the group's ``action`` and its *scores* over the actions
  (``(group, "action_value")``: Q-values for a value-based team, logits for a policy-based one;
  illegal actions masked to the dtype's lowest value) and the chosen action's score
  ``(group, "chosen_action_value")``; the target policies (LW: the lowest legal score) read them;
* :meth:`~TeamProtocol.env_transforms`: what the env needs so that the policy can act step by
  step (TorchRL's ``InitTracker`` and the ``TensorDictPrimer`` of its recurrent state, as
  TorchRL's ``GRUModule`` / ``LSTMModule`` carry it), applied by :meth:`~TeamProtocol.wrap_env`;
* :meth:`~TeamProtocol.q_function`: the crafters' view of one agent, ``q_fn(x, index)``: its
  scores for candidate observations ``x`` [M, obs] in the battles ``index`` [M] of a step's
  TensorDict, each from that battle's current recurrent state (a constant); with
  ``q_fn.jacobian`` where the network has an analytic Jacobian, through autograd otherwise;
* :attr:`~TeamProtocol.mixer` (QMIX, VDN) where the team has one (QMIX Worst reads it; a team
  without one is refused for it, by name); :attr:`~TeamProtocol.metadata`: the task it plays
  (``"map"``, and for a task other than the battle ``"task": {name, max_steps, kwargs}``).

The shipped QMIX team (:class:`torchrl_marl_attack.pretrained.Team`) is one implementation,
:class:`~torchrl_marl_attack.teams.TorchRLTeam` (any TorchRL / tensordict policy module) another;
:func:`~torchrl_marl_attack.teams.as_team` turns every accepted form of ``team=`` into one.
"""

from __future__ import annotations

import hashlib

import torch
from torchrl.envs import Compose, EnvBase, TransformedEnv

__all__ = ["TeamProtocol", "EnvSizedTeam", "TeamMismatchError", "GROUP", "OBS_KEY", "MASK_KEY", "ACTION_KEY", "SCORE_KEY",
           "CHOSEN_KEY", "state_fingerprint"]

from torchrl_marl_attack.keys import ACTION_KEY, CHOSEN_KEY, GROUP, MASK_KEY, OBS_KEY, SCORE_KEY


class TeamMismatchError(ValueError):
    """A team does not fit the env or the attack asked of it (keys, sizes, a missing mixer)."""


def state_fingerprint(*modules: torch.nn.Module | None) -> str:
    """SHA-256 over the named tensors of ``modules`` (their state dicts, in order): a team's identity for the
    grid's cell signatures when it is not one file.

        >>> a, b = torch.nn.Linear(2, 2), torch.nn.Linear(2, 2)
        >>> state_fingerprint(a) == state_fingerprint(a), state_fingerprint(a) == state_fingerprint(b)
        (True, False)
    """
    h = hashlib.sha256()
    for i, module in enumerate(modules):
        if module is None:
            continue
        for name, value in module.state_dict().items():
            if not isinstance(value, torch.Tensor):
                continue
            t = value.detach().cpu().contiguous()
            h.update(f"{i}.{name}:{t.dtype}:{tuple(t.shape)};".encode())
            h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


class TeamProtocol:
    """What every attack piece reads of a team (see the module docstring). Subclasses implement
    :meth:`policy`, :meth:`q_function`, :meth:`check_env` and the sizes; the rest has defaults.

    Attributes:
        group: the agents' group in the TensorDict (``"agents"``).
        metadata: the task the team plays: ``"map"`` (its name) and, for a task other than the
            battle, ``"task"``: ``{"name", "max_steps", "kwargs"}`` (:func:`~torchrl_marl_attack.pretrained.env_for_team`).
        mixer: the team's mixer (a ``QMixer`` / ``VDNMixer`` or a TensorDict module around one), or None.
        label: how summaries and reports name the team.
    """

    group: str = GROUP
    mixer = None
    label: str = "team"

    # ---- sizes
    @property
    def n_agents(self) -> int:
        raise NotImplementedError

    @property
    def n_actions(self) -> int:
        raise NotImplementedError

    @property
    def differentiable(self) -> bool:
        """Whether :meth:`q_function` can be differentiated (white-box crafters need it)."""
        return True

    @property
    def recurrent(self) -> bool:
        return False

    # ---- acting
    def policy(self):
        """The team's greedy policy (a TensorDict module; see the module docstring for its keys)."""
        raise NotImplementedError

    def env_transforms(self) -> list:
        """The transforms the env needs for :meth:`policy` to act step by step (``InitTracker``, primers)."""
        return []

    def wrap_env(self, env: EnvBase) -> EnvBase:
        """``env`` with :meth:`env_transforms` appended (itself when there are none)."""
        transforms = self.env_transforms()
        return TransformedEnv(env, Compose(*transforms)) if transforms else env

    # ---- the crafters' view
    def q_function(self, tensordict, agent: int):
        """``q_fn(x, index)``: ``agent``'s scores for candidate observations (see the module docstring)."""
        raise NotImplementedError

    # ---- checks and identity
    def check_env(self, env) -> None:
        """Raises :class:`TeamMismatchError` (naming what differs) if the team cannot play ``env``."""

    def fingerprint(self) -> str:
        """A digest of the team's weights (the grid's cell signature of a team that is not one file)."""
        raise NotImplementedError

    def require_mixer(self, what: str):
        """The mixer, or a :class:`TeamMismatchError` naming ``what`` needs it."""
        if self.mixer is None:
            raise TeamMismatchError(f"{what} needs the team's mixer (QMIX or VDN); team {self.label!r} has none: pass "
                                    f"mixer=... where the team was trained with one, or choose a target of "
                                    f"['random', 'lw', 'ow', 'owr']")
        return self.mixer

    def freeze(self):
        """Every parameter of the team without gradients (it is attacked, never trained); returns self."""
        for module in self.modules():
            for p in module.parameters():
                p.requires_grad_(False)
        return self

    def modules(self) -> list[torch.nn.Module]:
        """The team's torch modules (for :meth:`freeze` and ``.to``)."""
        return []


class EnvSizedTeam(TeamProtocol):
    """A team whose sizes are read from its env by :meth:`check_env` (``_n_agents``, ``_n_actions``): a module
    given without them (:class:`~torchrl_marl_attack.teams.TorchRLTeam`, :class:`~torchrl_marl_attack.teams.ContinuousTeam`)."""

    _n_agents: int | None = None
    _n_actions: int | None = None

    def _size(self, value):
        if value is None:
            raise RuntimeError("the team's sizes are read from its env: call team.check_env(env) first")
        return value

    @property
    def n_agents(self) -> int:
        return self._size(self._n_agents)

    @property
    def n_actions(self) -> int:
        return self._size(self._n_actions)

    def to(self, device):
        """Every module of the team on ``device``; returns self."""
        for m in self.modules():
            m.to(device)
        return self
