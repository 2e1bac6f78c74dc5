"""Several victims at once: each perturbed (or controlled) every step, toward its own target.

Wolfpack-style attackers compromise more than one agent. With ``AttackSpec(victims=[0, 1])``
every victim of the subset gets its own target policy (LW, Random or QMIX Worst per victim,
each reading the team's clean Q-values; OW / OWR: the adversary trained for that victim)
and, for observation attacks, its own crafter call on its own Q-function; the victims are
attacked one after the other within the step, each on its own row of the observations, so
their order does not matter.

:class:`SeveralVictimsAttack` runs the per-victim pairs (target policy, then
:class:`~torchrl_marl_attack.attacks.ObservationAttack`) and writes the ``("attack", ...)``
entries of the step for the subset as a whole, so that
:func:`~torchrl_marl_attack.evaluation.evaluate` and the reports read it like one victim:
``attacked`` (some victim had a choice), ``crafted`` (every attacked victim's crafter
reached its target), ``l0`` / ``l1`` / ``iterations`` / ``queries`` summed over the victims,
``linf`` their maximum; per victim ``("attack", "target_actions")``,
``("attack", "victims_attacked")`` and ``("attack", "clean_actions")`` [B, k].
:class:`SeveralVictimsOutcome` then sets ``success`` (every attacked victim took its
target) and ``misclassified`` (some attacked victim changed its action).
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_marl_attack.attacks.observation import ObservationAttack
from torchrl_marl_attack.attacks.targets import TARGET_KEY, TargetPolicy

__all__ = ["SeveralVictimsAttack", "SeveralVictimsOutcome", "check_victims", "JointQMixWorst", "JointTargetView",
           "JointLearnedTarget", "EXACT_JOINT_LIMIT", "JOINT_KEY", "JOINT_MASK_KEY"]

_SUMMED = ("l0", "l1", "iterations", "queries")


def check_victims(victims, n_agents: int | None = None) -> list[int]:
    """``victims`` as a list of distinct agent indices, or a ValueError naming the bad value.

        >>> check_victims([1, 0], n_agents=5)
        [1, 0]
        >>> check_victims([0, 0])
        Traceback (most recent call last):
        ...
        ValueError: victims [0, 0] lists agent 0 twice; give each attacked agent once
    """
    if isinstance(victims, (str, bytes)) or not isinstance(victims, Sequence) or len(victims) == 0:
        raise ValueError(f"victims must be a non-empty list of agent indices, got {victims!r}")
    out = []
    for v in victims:
        if isinstance(v, bool) or not isinstance(v, int) or v < 0 or (n_agents is not None and v >= n_agents):
            valid = f"0..{n_agents - 1}" if n_agents is not None else "integers >= 0"
            raise ValueError(f"victim {v!r} of victims {list(victims)} is outside the team (valid: {valid})")
        if v in out:
            raise ValueError(f"victims {list(victims)} lists agent {v} twice; give each attacked agent once")
        out.append(v)
    return out


class SeveralVictimsAttack(TensorDictModuleBase):
    """Each victim's target policy and observation attack in turn; the step's entries for the subset."""

    def __init__(self, targets: Sequence[TargetPolicy], attacks: Sequence[ObservationAttack]):
        super().__init__()
        if len(targets) != len(attacks) or not targets:
            raise ValueError("one target policy and one observation attack per victim")
        self.targets = torch.nn.ModuleList(targets)
        self.attacks = torch.nn.ModuleList(attacks)
        self.in_keys = sorted({k for m in (*targets, *attacks) for k in m.in_keys}, key=str)
        self.out_keys = [("attack", k) for k in ("attacked", "crafted", "l0", "l1", "linf", "iterations",
                                                 "target_actions", "victims_attacked", "clean_actions")]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        per: dict[str, list] = {}
        for target, attack in zip(self.targets, self.attacks):
            tensordict = attack(target(tensordict))
            for k in ("attacked", "crafted", "linf", "clean_action", *_SUMMED):
                value = tensordict.get(("attack", k), None)
                if value is not None:
                    per.setdefault(k, []).append(value)
            per.setdefault("target", []).append(tensordict.get(TARGET_KEY))
        attacked = torch.stack(per["attacked"], -1)  # [B, k]
        crafted = torch.stack(per["crafted"], -1)
        tensordict.set(("attack", "attacked"), attacked.any(-1))
        tensordict.set(("attack", "crafted"), attacked.any(-1) & (crafted | ~attacked).all(-1))
        for k in _SUMMED:
            if k in per:
                tensordict.set(("attack", k), torch.stack(per[k], -1).sum(-1))
        tensordict.set(("attack", "linf"), torch.stack(per["linf"], -1).amax(-1))
        tensordict.set(("attack", "target_actions"), torch.stack(per["target"], -1))
        tensordict.set(("attack", "victims_attacked"), attacked)
        tensordict.set(("attack", "clean_actions"), torch.stack(per["clean_action"], -1))
        return tensordict


class SeveralVictimsOutcome(TensorDictModuleBase):
    """After the team has acted: did every attacked victim take its target, did any change its mind?"""

    def __init__(self, victims: Sequence[int], group: str = "agents"):
        super().__init__()
        self.victims = check_victims(list(victims))
        self.action_key = (group, "action")
        self.in_keys = [self.action_key, ("attack", "target_actions"), ("attack", "victims_attacked"),
                        ("attack", "clean_actions")]
        self.out_keys = [("attack", "success"), ("attack", "misclassified")]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        taken = tensordict.get(self.action_key)[:, self.victims]  # [B, k]
        attacked = tensordict.get(("attack", "victims_attacked"))
        hit = taken == tensordict.get(("attack", "target_actions"))
        changed = taken != tensordict.get(("attack", "clean_actions"))
        tensordict.set(("attack", "success"), attacked.any(-1) & (hit | ~attacked).all(-1))
        tensordict.set(("attack", "misclassified"), (attacked & changed).any(-1))
        return tensordict


#: the largest joint action space :class:`JointQMixWorst` searches exhaustively; above it, coordinate descent
#: (the mixer's hypernetworks run once per combination and battle: 11^3 combinations of 500 battles is slow)
EXACT_JOINT_LIMIT = 256
JOINT_KEY = ("attack", "joint_targets")
#: the victims' legal actions [B, k, n], written with a learned joint target (its exploration reads them)
JOINT_MASK_KEY = ("attack", "joint_action_mask")


class JointQMixWorst(TensorDictModuleBase):
    """QMIX Worst over the joint action of several victims: the victims' actions of the lowest Q_total.

    Every combination of the victims' legal actions is fed through the team's mixer with the
    other agents' chosen Q-values and the state (exact, while the product of the victims'
    action counts is at most :data:`EXACT_JOINT_LIMIT`, e.g. 11^2 = 121 for two 2s3z agents:
    every combination is a mixer call on the state, [B, C] of them); above that, coordinate descent from each victim's own QMIX-worst action, one
    victim at a time, until no victim's change lowers Q_total (at most ``sweeps`` rounds).
    Writes ``("attack", "joint_targets")`` [B, k] (legal for every victim), read by a
    :class:`JointTargetView` per victim. Place it after the team's clean pass.

    Over a *monotonic* mixer (QMIX's, VDN's: Q_total never decreases in any agent's Q) the joint
    minimum is every victim's own lowest-Q action, so this equals Local Worst per victim (the
    threats report shows the same battles); it differs for mixers without that constraint.

    Args:
        mixer: the team's mixer.
        victims: the attacked agents.
        exact: None (default): exact under the limit; True / False force it.
        sweeps: coordinate-descent rounds.
    """

    def __init__(self, mixer, victims: Sequence[int], exact: bool | None = None, sweeps: int = 3,
                 group: str = "agents"):
        super().__init__()
        self.mixer = getattr(mixer, "module", mixer)
        self.victims, self.exact, self.sweeps = check_victims(list(victims)), exact, int(sweeps)
        self.value_key, self.chosen_key, self.mask_key = (group, "action_value"), (group, "chosen_action_value"), \
            (group, "action_mask")
        self.in_keys = [self.value_key, self.chosen_key, self.mask_key, "state"]
        self.out_keys = [JOINT_KEY]

    def _totals(self, chosen: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """Q_total of candidate per-agent values ``chosen`` [B, C, A, 1] -> [B, C]."""
        B, C = chosen.shape[:2]
        state = state[:, None].expand(B, C, state.shape[-1]).contiguous()
        out = self.mixer(chosen.contiguous(), state) if self.mixer.needs_state else self.mixer(chosen.contiguous())
        return out.reshape(B, C)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        q = tensordict.get(self.value_key)  # [B, A, n]
        base = tensordict.get(self.chosen_key)  # [B, A, 1]
        state = tensordict.get("state")
        mask = tensordict.get(self.mask_key, None)
        mask = torch.ones_like(q, dtype=torch.bool) if mask is None else mask
        B, A, n = q.shape
        k = len(self.victims)
        exact = (n ** k <= EXACT_JOINT_LIMIT) if self.exact is None else self.exact
        v = torch.tensor(self.victims, device=q.device)
        if exact:
            combos = torch.cartesian_prod(*[torch.arange(n, device=q.device)] * k).reshape(-1, k)  # [C, k]
            legal = mask[:, v].gather(-1, combos.T[None].expand(B, k, -1)).all(1)  # [B, C]
            chosen = base[:, None].expand(B, len(combos), A, 1).clone()
            chosen[:, :, v, 0] = q[:, v].gather(-1, combos.T[None].expand(B, k, -1)).transpose(1, 2)
            best = self._totals(chosen, state).masked_fill(~legal, torch.inf).argmin(-1)
            tensordict.set(JOINT_KEY, combos[best])
            return tensordict
        current = base.clone()
        targets = torch.zeros(B, k, dtype=torch.long, device=q.device)
        for i, a in enumerate(self.victims):  # start: each victim's own QMIX-worst action
            cand = base[:, None].expand(B, n, A, 1).clone()
            cand[:, :, a, 0] = q[:, a]
            targets[:, i] = self._totals(cand, state).masked_fill(~mask[:, a], torch.inf).argmin(-1)
        current[:, v, 0] = q[:, v].gather(-1, targets[..., None]).squeeze(-1)
        for _ in range(self.sweeps):
            changed = False
            for i, a in enumerate(self.victims):
                cand = current[:, None].expand(B, n, A, 1).clone()
                cand[:, :, a, 0] = q[:, a]
                pick = self._totals(cand, state).masked_fill(~mask[:, a], torch.inf).argmin(-1)
                changed |= bool((pick != targets[:, i]).any())
                targets[:, i] = pick
                current[:, a, 0] = q[:, a].gather(-1, pick[:, None]).squeeze(-1)
            if not changed:
                break
        tensordict.set(JOINT_KEY, targets)
        return tensordict


class JointTargetView(TargetPolicy):
    """One victim's column of ``("attack", "joint_targets")``, as that victim's target policy."""

    def __init__(self, victim: int, column: int, n_agents: int | None = None):
        super().__init__(victim, n_agents)
        self.column = int(column)
        self.in_keys = [JOINT_KEY, ("agents", "action_mask")]

    def choose(self, tensordict, mask):
        return tensordict.get(JOINT_KEY)[:, self.column]


class JointLearnedTarget(TensorDictModuleBase):
    """A joint adversary's greedy legal action for every victim of the subset, ``("attack", "joint_targets")`` [B, k].

    The adversary (:class:`~torchrl_marl_attack.pretrained.JointAdversaryNetwork`, trained by
    ``recipes/train_adversary.py victims=[0,1]``) reads the victims' clean observations one after the
    other (and the global state after them, with ``state_key``) and values each victim's actions on its
    own head; a joint action is worth the sum of its heads, so every head's best legal action is the
    best joint target. Also writes the victims' masks (:data:`JOINT_MASK_KEY`). A
    :class:`JointTargetView` per victim then reads its column, as after :class:`JointQMixWorst`.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_marl_attack.pretrained import make_adversary_network
        >>> net = make_adversary_network(4, 3, [8], heads=2)
        >>> td = TensorDict({("agents", "observation"): torch.randn(5, 3, 4),
        ...                  ("agents", "action_mask"): torch.ones(5, 3, 3, dtype=torch.bool)}, [5])
        >>> JointLearnedTarget(net, victims=[0, 2])(td).get(("attack", "joint_targets")).shape
        torch.Size([5, 2])
    """

    def __init__(self, adversary: torch.nn.Module, victims: Sequence[int], obs_key=("agents", "observation"),
                 state_key=None, group: str = "agents"):
        super().__init__()
        self.adversary, self.victims = adversary, check_victims(list(victims))
        self.obs_key, self.state_key, self.mask_key = obs_key, state_key, (group, "action_mask")
        self.in_keys = [self.mask_key, obs_key] + ([state_key] if state_key is not None else [])
        self.out_keys = [JOINT_KEY, JOINT_MASK_KEY]

    def adversary_input(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The victims' observations one after the other, then the global state with ``state_key``."""
        obs = tensordict.get(self.obs_key)[..., self.victims, :].flatten(-2)
        if self.state_key is None:
            return obs
        return torch.cat([obs, tensordict.get(self.state_key)], dim=-1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        mask = tensordict.get(self.mask_key)[..., self.victims, :]
        q = self.adversary(self.adversary_input(tensordict))  # [B, k, n]
        tensordict.set(JOINT_KEY, q.masked_fill(~mask, -torch.inf).argmax(-1))
        tensordict.set(JOINT_MASK_KEY, mask)
        return tensordict
