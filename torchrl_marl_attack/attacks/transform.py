"""The attack as a TorchRL env transform: a user's own loop runs under attack unchanged.

:class:`ObservationAttackTransform` perturbs the victim's observation in the env's output, so that
``env.rollout``, a TorchRL collector or another library's evaluation loop, with the team's own
policy, plays under the attack of an :class:`~torchrl_marl_attack.attacks.AttackSpec`::

    env = team.wrap_env(make_task_env("vmas:navigation", ...))     # the team's InitTracker / primers first
    env = env.append_transform(ObservationAttackTransform(spec, team))
    rollout = env.rollout(100, policy)                             # the user's policy, unchanged

It is the module form (:func:`~torchrl_marl_attack.attacks.build_attack_policy`) seen from the
env's side: at every output (reset and step) it runs that attacked policy on the TensorDict the
team is about to act on, keeps the observations it produced (the victim's perturbed) and the
``("attack", ...)`` entries it measured, and drops its actions: the team's own policy then acts on
what the victim sees. For a deterministic team (greedy, the policy whose scores the attack read)
and a deterministic target (LW, QMIX Worst, a learned one), the battles and the numbers are the
module form's, step for step (the tests compare them); a random target draws its targets per
output rather than per policy call, so its draws differ where some battles restart while others
run. ``success`` and ``misclassified`` say what the team *will* do on the perturbed observation
when its policy is the greedy one of ``team``.

Observation attacks only (``threat="perturb"``): direct control replaces an action, which is the
policy's side, not the env's (use the module form).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

__all__ = ["ObservationAttackTransform"]


class ObservationAttackTransform(Transform):
    """Perturbs the victim's observation in the env's output by the attack ``spec`` on ``team``.

    Args:
        spec: an :class:`~torchrl_marl_attack.attacks.AttackSpec` (or its dict) with ``threat="perturb"``.
        team: any form of ``team=`` (:func:`~torchrl_marl_attack.teams.as_team`): the team under attack,
            whose scores the attacker reads.
        env: the env the battles run in (its layout, bounds and sizes); default: the env this transform
            is appended to (its parent).
        task: the task of a team given as a policy module (as :func:`~torchrl_marl_attack.teams.as_team` takes it).
        device: where the attack runs (default: the env's).

    Example:
        >>> import torchrl_marl_attack as tma
        >>> from torchrl_marl_attack.attacks import AttackSpec
        >>> from torchrl_marl_attack.pretrained import load_pretrained
        >>> team = load_pretrained("qmix_2s3z")
        >>> env = team.wrap_env(tma.make_env("2s3z", num_envs=4, seed=0))
        >>> env = env.append_transform(ObservationAttackTransform(AttackSpec("perturb", target="lw", crafter="djsma"), team))
        >>> td = env.rollout(3, team.policy(), break_when_any_done=False)
        >>> seen = td.get(("agents", "observation"))[:, :, 0]   # what agent 0 saw
        >>> td["attack", "l1"].shape, bool((td["attack", "clean_observation"] != seen).any())
        (torch.Size([4, 3]), True)
    """

    def __init__(self, spec, team, env=None, device=None, task=None):
        super().__init__(in_keys=[], out_keys=[])
        from torchrl_marl_attack.attacks.spec import AttackSpec
        from torchrl_marl_attack.teams.resolve import as_team

        spec = spec if isinstance(spec, AttackSpec) else AttackSpec.from_dict(spec)
        if spec.threat != "perturb":
            raise ValueError(f"ObservationAttackTransform runs observation attacks (threat 'perturb'), not "
                             f"{spec.threat!r}: direct control replaces the victim's action, use the module form "
                             f"(build_attack_policy)")
        self.spec = spec
        self.team = team if hasattr(team, "q_function") and task is None else as_team(team, task=task)
        self._env, self._device = env, device
        self._policy = None
        self._attack_specs = None

    # ---- the attacked policy, built once from the env
    def _battle_env(self):
        """(the env whose specs the attack reads, the env whose task it reads): the given one, else this
        transform's parent (the env before it) and its container (the env that holds it: a task env's
        layout and sizes are its own, which a parent rebuilt by TorchRL has not)."""
        if self._env is not None:
            return self._env, self._env
        parent = self.parent
        if parent is None:
            raise RuntimeError("ObservationAttackTransform needs its env: append it to one (env.append_transform) "
                               "or pass env=...")
        return parent, _EnvView(parent, self.container)

    def _build(self):
        from torchrl_marl_attack.attacks.build import build_attack_policy

        specs, env = self._battle_env()
        self.team.check_env(specs)
        return build_attack_policy(self.spec, self.team, env, device=self._device)

    def attacked_policy(self):
        """The module form of the attack (:func:`~torchrl_marl_attack.attacks.build_attack_policy`), built on
        first use; every check of the spec against the team and the env happens there."""
        if self._policy is None:
            self._policy = self._build()
        return self._policy

    def _attack(self, td: TensorDictBase) -> TensorDictBase:
        view = td.clone(False)
        with torch.no_grad():
            view = self.attacked_policy()(view)
        obs_key = (self.team.group, "observation")
        td.set(obs_key, view.get(obs_key))
        td.set("attack", view.get("attack").clone(False))
        return td

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._attack(next_tensordict)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._attack(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None or bool(reset.all()):
            return self._attack(tensordict_reset)
        rows = reset.reshape(-1).nonzero().squeeze(-1)  # a partial reset: only the battles that restart
        if rows.numel() == 0:
            return tensordict_reset
        sub = self._attack(tensordict_reset[rows].clone())
        obs_key = (self.team.group, "observation")
        obs = tensordict_reset.get(obs_key).clone()
        obs[rows] = sub.get(obs_key)
        tensordict_reset.set(obs_key, obs)
        previous = tensordict_reset.get("attack", None)
        if previous is None:
            previous = sub.get("attack").expand(tensordict_reset.batch_size).clone().zero_()
        else:
            previous = previous.clone()
        previous[rows] = sub.get("attack")
        tensordict_reset.set("attack", previous)
        return tensordict_reset

    # ---- specs: the ("attack", ...) entries, read off one run of the attack on the env's zero observations
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if self._attack_specs is None:
            fake = observation_spec.zero()
            batch = observation_spec.shape
            view = fake.reshape(-1) if len(batch) != 1 else fake
            with torch.no_grad():  # a policy of its own: the battles' policy (a random target's draws) is untouched
                out = self._build()(view.clone())
            attack = out.get("attack")
            self._attack_specs = {k: (tuple(v.shape[1:]), v.dtype) for k, v in attack.items(True, True)}
        specs = {}
        for key, (shape, dtype) in self._attack_specs.items():
            specs[key] = Unbounded(shape=(*observation_spec.shape, *shape), dtype=dtype, device=observation_spec.device)
        attack = Composite(shape=observation_spec.shape, device=observation_spec.device)
        for key, spec in specs.items():
            attack[key] = spec
        observation_spec["attack"] = attack
        return observation_spec


class _EnvView:
    """An env's specs from ``specs`` (the env before the attack: no recursion into the attack's own spec) and
    everything else (layout, sizes, map, battle, task) from ``holder``."""

    _SPECS = ("observation_spec", "full_observation_spec", "full_action_spec", "action_spec", "device", "batch_size")

    def __init__(self, specs, holder):
        self._specs, self._holder = specs, holder if holder is not None else specs

    def __getattr__(self, name):
        if name in self._SPECS:
            return getattr(self._specs, name)
        return getattr(self._holder, name)
