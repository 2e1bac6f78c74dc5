"""Every agent a potential adversary: the attack a robust team trains against.

The paper's second defence ("formulating all agents as potential adversaries during the
MARL centralized training, so that an agent can react better to adversarial actions during
execution"). :class:`TrainingAttack` goes after the team's (exploring) policy in the
Collector: at the start of each battle, with probability ``p``, it draws one agent
uniformly (any agent may be compromised) and one attack of the ``mix``, and for the whole
battle that agent's action is replaced by the attack's target action. It marks the replaced
actions in ``("attack", "forced")`` ([B, n_agents] bool), which
:class:`~torchrl_marl_attack.objectives.RecurrentQMixerLoss` reads so that the team's
Bellman target values a forced agent by the action it was actually forced into next, not
by its own greedy one (the adversary, not the team, chooses that action).

Attacks of the mix (:data:`TRAINING_ATTACKS`):

* ``random``: a uniformly random legal action;
* ``lw``: Local Worst, the agent's legal action of lowest Q-value (on the team's current
  network, so it follows the team as it learns);
* ``ow`` / ``owr``: a learned adversary per agent (shipped ones, or those an ATLA phase of
  :func:`~torchrl_marl_attack.training.train_robust_team` retrained against the current team).

The draws are per battle and stored in the TensorDict (``("attack", "train_victim")``,
``("attack", "train_kind")``, carried to the next step and redrawn where ``"is_init"``),
so that a battle is attacked from start to end by one attack, as at evaluation.

    >>> import torch
    >>> from tensordict import TensorDict
    >>> attack = TrainingAttack(n_agents=2, p=1.0, mix={"lw": 1.0}, seed=0)
    >>> td = TensorDict({"agents": {"action": torch.tensor([[1, 1]]),
    ...                             "action_value": torch.tensor([[[0.0, 1.0, 2.0], [3.0, 1.0, 0.5]]]),
    ...                             "action_mask": torch.ones(1, 2, 3, dtype=torch.bool)},
    ...                  "is_init": torch.ones(1, 1, dtype=torch.bool)}, [1])
    >>> td = attack(td)
    >>> forced = td["attack", "forced"][0]; int(forced.sum())    # one agent per attacked battle
    1
    >>> td["agents", "action"][0, forced].item() == (0 if forced[0] else 2)   # its worst action
    True
"""

from __future__ import annotations

from typing import Mapping

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_marl_attack.attacks.targets import LearnedTarget
from torchrl_marl_attack.modules.heuristic import sample_legal

__all__ = ["TrainingAttack", "TRAINING_ATTACKS", "check_training_attack", "make_training_attack", "FORCED_KEY"]

#: the attacks a training mix may name
TRAINING_ATTACKS = ("random", "lw", "ow", "owr")
LEARNED = ("ow", "owr")
from torchrl_marl_attack.keys import FORCED_KEY
_VICTIM, _KIND = ("attack", "train_victim"), ("attack", "train_kind")


def check_training_attack(p, mix: Mapping | None) -> dict:
    """``p`` in [0, 1] and a mix {attack: weight >= 0} of known attacks with a positive total.

        >>> check_training_attack(0.5, {"lw": 1, "owr": 1})
        {'lw': 1.0, 'owr': 1.0}
        >>> check_training_attack(1.5, {"lw": 1})
        Traceback (most recent call last):
        ...
        ValueError: p (the probability that a training battle is attacked) must be in [0, 1], got 1.5
        >>> check_training_attack(0.5, {"jsma": 1})
        Traceback (most recent call last):
        ...
        ValueError: unknown attack 'jsma' in the training mix; choose from ['random', 'lw', 'ow', 'owr']
    """
    if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0 <= p <= 1:
        raise ValueError(f"p (the probability that a training battle is attacked) must be in [0, 1], got {p!r}")
    mix = dict(mix or {})
    if not mix:
        raise ValueError(f"the training mix is empty; give weights for some of {list(TRAINING_ATTACKS)}")
    out = {}
    for name, weight in mix.items():
        if name not in TRAINING_ATTACKS:
            raise ValueError(f"unknown attack {name!r} in the training mix; choose from {list(TRAINING_ATTACKS)}")
        if isinstance(weight, bool) or not isinstance(weight, (int, float)) or weight < 0:
            raise ValueError(f"the weight of {name!r} in the training mix must be a number >= 0, got {weight!r}")
        out[name] = float(weight)
    if sum(out.values()) <= 0:
        raise ValueError(f"the training mix {out} has no positive weight")
    return out


class TrainingAttack(TensorDictModuleBase):
    """Per battle, with probability ``p``, one random agent controlled by one attack of ``mix``.

    Args:
        n_agents: team size (every agent may be drawn).
        p: probability that a battle is attacked, in [0, 1].
        mix: ``{attack: weight}`` over :data:`TRAINING_ATTACKS`.
        adversaries: for ``ow`` / ``owr``: ``{agent: Adversary}`` (see
            :func:`~torchrl_marl_attack.pretrained.load_adversary`), one for every agent.
        seed: seed of the draws (its own generator: the team's exploration is unaffected).

    Place it after the team policy and its exploration: it reads ``("agents", "action")``,
    ``("agents", "action_value")`` (LW) and the mask, and writes the overridden actions and
    :data:`FORCED_KEY`.
    """

    def __init__(self, n_agents: int, p: float, mix: Mapping[str, float], adversaries: Mapping | None = None,
                 seed: int = 0, group: str = "agents"):
        super().__init__()
        mix = check_training_attack(p, mix)
        self.n_agents, self.p, self.seed = int(n_agents), float(p), int(seed)
        self.kinds = [k for k, w in mix.items() if w > 0]
        self.register_buffer("weights", torch.tensor([mix[k] for k in self.kinds], dtype=torch.float))
        needs = [k for k in self.kinds if k in LEARNED]
        self.learned = torch.nn.ModuleList()
        if needs:
            adversaries = dict(adversaries or {})
            missing = [a for a in range(self.n_agents) if a not in adversaries]
            if missing:
                raise ValueError(f"the training mix names {needs}: every agent needs an adversary (agents "
                                 f"{list(range(self.n_agents))}), missing for {missing}")
            for a in range(self.n_agents):
                adv = adversaries[a]
                victim = adv.metadata.get("victim", a)
                if victim != a:
                    raise ValueError(f"the adversary given for agent {a} was trained for victim {victim}")
                self.learned.append(LearnedTarget(adv.network, victim=a, n_agents=self.n_agents,
                                                  obs_key=(group, "observation"),
                                                  state_key="state" if adv.metadata.get("state_dim", 0) else None))
        self.action_key, self.value_key, self.mask_key = (group, "action"), (group, "action_value"), (group, "action_mask")
        self.in_keys = [self.action_key, self.value_key, self.mask_key, "is_init", _VICTIM, _KIND]
        self.out_keys = [self.action_key, FORCED_KEY, ("next", *_VICTIM), ("next", *_KIND)]
        self._generator = None

    def _gen(self, device) -> torch.Generator:
        if self._generator is None or self._generator.device != torch.device(device):
            self._generator = torch.Generator(device=device)
            self._generator.manual_seed(self.seed)
        return self._generator

    def _targets(self, kind: str, td: TensorDictBase, mask: torch.Tensor) -> torch.Tensor:
        """Every agent's target action under ``kind``, [B, n_agents]."""
        if kind == "random":
            return sample_legal(mask, self._gen(mask.device))
        if kind == "lw":
            return td.get(self.value_key).masked_fill(~mask, torch.inf).argmin(-1)
        return torch.stack([t.choose(td, mask[:, a]) for a, t in enumerate(self.learned)], dim=-1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.action_key)
        B, device = action.shape[0], action.device
        gen = self._gen(device)
        victim = tensordict.get(_VICTIM, None)
        kind = tensordict.get(_KIND, None)
        fresh = torch.full((B,), -1, dtype=torch.long, device=device)
        victim = fresh.clone() if victim is None else victim
        kind = fresh.clone() if kind is None else kind
        new = tensordict.get("is_init", None)
        new = torch.ones(B, dtype=torch.bool, device=device) if new is None else new.reshape(B)
        if new.any():  # one draw per battle, at its first step
            attacked = torch.rand(B, generator=gen, device=device) < self.p
            drawn = torch.randint(self.n_agents, (B,), generator=gen, device=device)
            drawn_kind = torch.multinomial(self.weights.to(device).expand(B, -1), 1, generator=gen).squeeze(-1)
            victim = torch.where(new, torch.where(attacked, drawn, -1), victim)
            kind = torch.where(new, torch.where(attacked, drawn_kind, -1), kind)
        mask = tensordict.get(self.mask_key, None)
        if mask is None:
            mask = torch.ones_like(tensordict.get(self.value_key), dtype=torch.bool)
        forced = torch.zeros(B, self.n_agents, dtype=torch.bool, device=device)
        forced[victim >= 0, victim[victim >= 0]] = True
        action = action.clone()
        for k, name in enumerate(self.kinds):
            rows = kind == k
            if rows.any():  # targets only for the battles this attack plays
                target = self._targets(name, tensordict, mask)
                here = forced & rows[:, None]
                action = torch.where(here, target, action)
        tensordict.set(self.action_key, action)
        tensordict.set(FORCED_KEY, forced)
        tensordict.set(("next", *_VICTIM), victim)
        tensordict.set(("next", *_KIND), kind)
        return tensordict


def make_training_attack(config: Mapping, env, seed: int = 0, device=None, p: float | None = None) -> TrainingAttack:
    """A :class:`TrainingAttack` from a config ``{p, mix, adversaries}`` (``recipes/config/train_robust_team.yaml``).

    ``adversaries`` maps each agent to an adversary checkpoint (a path or ``pretrained:<name>``);
    left out (or None), the shipped OW / OWR of the map for that agent
    (:func:`~torchrl_marl_attack.pretrained.shipped_adversary_name`), refused where none is
    shipped. Each is loaded with ``env``, so that one of another map or team size is refused
    here, before any battle. ``p`` overrides the config's (evaluation of the attacked team: 1).
    """
    from torchrl_marl_attack.pretrained import (PRETRAINED_ADVERSARIES, load_adversary, resolve_adversary_path,
                                                shipped_adversary_name)

    config = dict(config)
    unknown = sorted(set(config) - {"p", "mix", "adversaries", "select_on"})
    if unknown:
        raise ValueError(f"unknown adversarial-training option(s) {unknown}; valid: ['adversaries', 'mix', 'p', 'select_on']")
    mix = check_training_attack(config.get("p") if p is None else p, config.get("mix"))
    learned = [k for k, w in mix.items() if k in LEARNED and w > 0]
    if len(learned) > 1:
        raise ValueError(f"the training mix names both {learned}; one learned adversary per agent (give its "
                         "checkpoints under adversaries)")
    adversaries = {}
    if learned:
        given = {int(k): v for k, v in dict(config.get("adversaries") or {}).items()}
        outside = [a for a in given if not 0 <= a < env.n_agents]
        if outside:
            raise ValueError(f"adversaries for agents {outside} outside the team of {env.n_agents} "
                             f"(valid: 0..{env.n_agents - 1})")
        for a in range(env.n_agents):
            spec = given.get(a)
            if spec is None:
                name = shipped_adversary_name(learned[0], env.map.name, a)
                if name is None:
                    raise ValueError(f"no shipped {learned[0]} adversary for agent {a} of map {env.map.name!r} "
                                     f"(shipped: {sorted(PRETRAINED_ADVERSARIES)}); give adversaries.{a}=<path>")
                spec = f"pretrained:{name}"
            adversaries[a] = load_adversary(resolve_adversary_path(str(spec)), env=env, device=device or "cpu")
    return TrainingAttack(env.n_agents, config.get("p") if p is None else p, mix, adversaries, seed=seed).to(
        device or "cpu")
