"""The two-step attack on observations: lure the victim into the target action.

Each step, before the team acts, :class:`ObservationAttack` takes the target action
chosen by a target policy (step 1, :mod:`~torchrl_marl_attack.attacks.targets`) and
runs a crafter (step 2, :mod:`~torchrl_marl_attack.attacks.crafters`) on the
victim's observation, which it replaces by the perturbed one. The team policy then
acts on that TensorDict: only the victim sees the perturbed observation, and its
recurrent state evolves under what it saw; every other agent's input is untouched.
:class:`AttackOutcome` records, after the team has acted, whether the victim took the
target action and whether it changed its mind.

:func:`make_observation_attack_policy` composes the whole step::

    team policy (clean)  ->  target policy  ->  ObservationAttack  ->  team policy  ->  AttackOutcome

The first, clean pass gives the target policies the Q-values they read and the
victim's clean choice; the second pass is the team acting on what it sees. It is
one TensorDict module, so the same collectors, :func:`~torchrl_marl_attack.evaluation.evaluate`
and recipes serve clean, direct-control and attacked runs. Everything measured goes
to the ``"attack"`` sub-TensorDict (per battle, [B]):

* ``attacked``: the victim had a choice this step (at least two legal actions; a
  dead agent has only the no-op) and was attacked;
* ``crafted``: the crafter reached the target on the victim's Q-values;
* ``l0``, ``l1``, ``linf``: size of the perturbation; ``iterations``: crafter iterations;
* ``clean_observation``: the victim's unperturbed observation; ``clean_action``:
  the action it would have taken;
* ``success``: the victim took the target action; ``misclassified``: it took
  another action than its clean one (both False where not attacked);
* ``queries``: with a query-only victim (:mod:`~torchrl_marl_attack.attacks.access`), the
  victim's network evaluations the crafter asked for (absent otherwise).

The module needs the victim's Q-function as a factory ``victim_q(tensordict) ->
q_fn(x, index)`` (the crafters' protocol). For this project's
:class:`~torchrl_marl_attack.modules.AgentQNetwork`, pass
``lambda td: qnet.agent_q_function(td, victim)``; for any stateless per-agent
network on another env, :func:`stateless_q` builds one.
"""

from __future__ import annotations

from typing import Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential

from torchrl_marl_attack.attacks.crafters import (Crafter, compiled_sequential_jacobian, has_sequential_jacobian, reindex,
                                                 sequential_jacobian)
from torchrl_marl_attack.attacks.targets import TARGET_KEY, TargetPolicy, _check_victim

__all__ = ["ObservationAttack", "AttackOutcome", "make_observation_attack_policy", "stateless_q"]


def stateless_q(network: torch.nn.Module) -> Callable:
    """``victim_q`` for a stateless network mapping observations [M, D] to Q-values [M, n].

    An ``nn.Sequential`` of Linear / ReLU / Tanh layers gets an analytic Jacobian
    (:func:`~torchrl_marl_attack.attacks.crafters.sequential_jacobian`).
    """

    def q_fn(x, index):
        return network(x)

    if has_sequential_jacobian(network):
        q_fn.jacobian = lambda x, index, weights=None: sequential_jacobian(network, x, weights)
        q_fn.compiled_jacobian = lambda x, index, weights=None: compiled_sequential_jacobian(network, x, weights)

    def victim_q(tensordict):
        return q_fn

    return victim_q


class ObservationAttack(TensorDictModuleBase):
    """Perturb the victim's observation so that it takes ``("attack", "target_action")``.

    Args:
        crafter: a :class:`~torchrl_marl_attack.attacks.crafters.Crafter`.
        victim_q: ``victim_q(tensordict) -> q_fn(x, index)``, the victim's Q-values
            for candidate observations (see the module docstring).
        victim: index of the attacked agent.
        n_agents: team size (a victim outside it is refused early).
        group: the agents' group name in the TensorDict.
        enabled: False turns the module into the identity (clean runs stay
            bit-identical).

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_marl_attack.attacks import ItFGSM
        >>> net = torch.nn.Linear(4, 3)
        >>> td = TensorDict({"agents": {"observation": torch.zeros(2, 2, 4),
        ...                             "action": torch.zeros(2, 2, dtype=torch.long),
        ...                             "action_mask": torch.ones(2, 2, 3, dtype=torch.bool)},
        ...                  "attack": {"target_action": torch.tensor([1, 2])}}, [2])
        >>> attack = ObservationAttack(ItFGSM(epsilon=1.0, step_size=0.1), stateless_q(net), victim=1)
        >>> td = attack(td)
        >>> td["attack", "l1"].shape, bool((td["agents", "observation"][:, 0] == 0).all())
        (torch.Size([2]), True)
    """

    def __init__(self, crafter: Crafter, victim_q: Callable, victim: int = 0, n_agents: int | None = None,
                 group: str = "agents", enabled: bool = True):
        super().__init__()
        if not isinstance(crafter, Crafter):
            raise TypeError(f"crafter must be a Crafter (FGSM, ItFGSM, JSMA, DynamicJSMA), got {type(crafter).__name__}")
        self.crafter = crafter
        self.victim_q = victim_q
        self.victim = _check_victim(victim, n_agents)
        self.enabled = enabled
        self.obs_key, self.mask_key, self.action_key = (group, "observation"), (group, "action_mask"), (group, "action")
        self.in_keys = [self.obs_key, self.action_key, TARGET_KEY]
        self.out_keys = [self.obs_key] + [("attack", k) for k in
                                          ("attacked", "crafted", "l0", "l1", "linf", "iterations",
                                           "clean_observation", "clean_action")]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self.enabled:
            return tensordict
        if tensordict.batch_dims != 1:
            raise ValueError(f"ObservationAttack expects one batch dimension (parallel battles), "
                             f"got batch_size {tuple(tensordict.batch_size)}; reshape(-1) first")
        obs = tensordict.get(self.obs_key)
        if self.victim >= obs.shape[-2]:
            raise ValueError(f"victim {self.victim} is outside the team of {obs.shape[-2]} agents")
        x0 = obs[:, self.victim]
        target = tensordict.get(TARGET_KEY)
        mask = tensordict.get(self.mask_key, None)
        attacked = (mask[:, self.victim].sum(-1) > 1) if mask is not None else torch.ones_like(target, dtype=torch.bool)
        scheduled = tensordict.get(("attack", "scheduled"), None)  # a timed attack (attacks.timing) skips some steps
        if scheduled is not None:
            attacked = attacked & scheduled
        B = obs.shape[0]
        zeros_f = torch.zeros(B, device=obs.device, dtype=obs.dtype)
        zeros_l = torch.zeros(B, device=obs.device, dtype=torch.long)
        crafted, l0, l1, linf, iterations = torch.zeros_like(attacked), zeros_l, zeros_f, zeros_f, zeros_l.clone()
        x_adv = x0
        rows = attacked.nonzero().squeeze(1)
        queries = None
        if rows.numel():
            victim_q = self.victim_q(tensordict)
            q_fn = reindex(victim_q, rows)  # the crafter sees only the attacked rows
            legal = None if mask is None else mask[rows, self.victim]
            result = self.crafter(x0[rows], target[rows], q_fn, legal)
            x_adv = x0.clone()
            x_adv[rows] = result.x.detach()
            crafted = crafted.clone()
            crafted[rows] = result.success
            l0, l1, linf = zeros_l.clone(), zeros_f.clone(), zeros_f.clone()
            l0[rows], l1[rows], linf[rows], iterations[rows] = result.l0, result.l1, result.linf, result.iterations
            queries = getattr(victim_q, "queries", None)  # a query-only victim counts what was asked
        new_obs = obs.clone()
        new_obs[:, self.victim] = x_adv
        tensordict.set(self.obs_key, new_obs)
        tensordict.set(("attack", "clean_observation"), x0)
        tensordict.set(("attack", "clean_action"), tensordict.get(self.action_key)[:, self.victim].clone())
        for name, value in (("attacked", attacked), ("crafted", crafted), ("l0", l0), ("l1", l1), ("linf", linf),
                            ("iterations", iterations)):
            tensordict.set(("attack", name), value)
        if self.counts_queries:
            tensordict.set(("attack", "queries"), zeros_l.clone() if queries is None else queries)
        return tensordict

    @property
    def counts_queries(self) -> bool:
        """Whether the victim is query-only (:class:`~torchrl_marl_attack.attacks.access.QueryAccess`):
        then ``("attack", "queries")`` [B] holds the queries of each battle's step."""
        return bool(getattr(self.victim_q, "counts_queries", False))


class AttackOutcome(TensorDictModuleBase):
    """After the team has acted: did the victim take the target, did it change its mind?"""

    def __init__(self, victim: int = 0, group: str = "agents"):
        super().__init__()
        self.victim = _check_victim(victim, None)
        self.action_key = (group, "action")
        self.in_keys = [self.action_key, TARGET_KEY, ("attack", "attacked"), ("attack", "clean_action")]
        self.out_keys = [("attack", "success"), ("attack", "misclassified")]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if ("attack", "attacked") not in tensordict.keys(True):
            return tensordict  # the attack is off
        taken = tensordict.get(self.action_key)[:, self.victim]
        attacked = tensordict.get(("attack", "attacked"))
        tensordict.set(("attack", "success"), attacked & (taken == tensordict.get(TARGET_KEY)))
        tensordict.set(("attack", "misclassified"), attacked & (taken != tensordict.get(("attack", "clean_action"))))
        return tensordict


def make_observation_attack_policy(team_policy: TensorDictModuleBase, target: TargetPolicy, crafter: Crafter,
                                   victim_q: Callable, enabled: bool = True,
                                   timing: TensorDictModuleBase | None = None) -> TensorDictSequential:
    """Team policy -> target -> :class:`ObservationAttack` -> team policy -> :class:`AttackOutcome`.

    Args:
        team_policy: the team's greedy policy (writes ``("agents", "action")`` and the
            Q-values the target policies read), e.g.
            :func:`~torchrl_marl_attack.modules.make_team_policy`.
        target: the target policy (its ``victim`` is attacked).
        crafter: the adversarial-example crafter.
        victim_q: the victim's Q-function factory (see :class:`ObservationAttack`).
        enabled: False gives the clean team's behaviour, bit for bit.
        timing: an :class:`~torchrl_marl_attack.attacks.timing.AttackTiming` (after the target
            policy): the attack runs only at the steps it schedules.
    """
    attack = ObservationAttack(crafter, victim_q, victim=target.victim, enabled=enabled)
    first = (team_policy, target) if timing is None else (team_policy, target, timing)
    return TensorDictSequential(*first, attack, team_policy, AttackOutcome(target.victim))
