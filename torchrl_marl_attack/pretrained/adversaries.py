"""Adversary checkpoints (OW / OWR, joint, budget-trained): saved, checked against the env and loaded."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import torch
from safetensors.torch import load_file, safe_open, save_file

from torchrl_marl_attack.utils import atomic_write
from torchrl_marl_attack.pretrained.checkpoint import CheckpointMismatchError, MAX_LAYER_SIZE, _check_tensor_shapes, _field, _versions, read_safetensors_metadata
from torchrl_marl_attack.pretrained.manifest import pretrained_adversary_path
from torchrl_marl_attack.pretrained.teams import read_metadata, warn_if_other_enemy_ai


def _validated_adversary_meta(meta: dict, path) -> dict:
    """Types and ranges of an adversary's metadata, then its tensor shapes, before anything is allocated."""
    if not isinstance(meta.get("map"), str):
        raise CheckpointMismatchError(f"{path}: metadata map={meta.get('map')!r} must be a map name")
    _field(meta, "obs_dim", path, int)
    _field(meta, "n_actions", path, int)
    _field(meta, "victim", path, int, low=0)
    if "state_dim" in meta:  # absent before the state-aware adversaries: the observation only
        _field(meta, "state_dim", path, int, low=0)
    timing = meta.get("timing")
    if timing is not None:  # trained under a step budget (timing="learned")
        f = timing.get("fraction") if isinstance(timing, dict) else None
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not 0 < f <= 1:
            raise CheckpointMismatchError(f"{path}: metadata timing={timing!r} must be {{'fraction': f}} with f in (0, 1]")
    victims = meta.get("victims")
    if victims is not None:  # a joint adversary: a head per victim, meta["victim"] the first
        if (not isinstance(victims, list) or len(victims) < 2 or len(set(map(str, victims))) != len(victims)
                or any(isinstance(v, bool) or not isinstance(v, int) or v < 0 for v in victims)
                or victims[0] != meta["victim"] or timing is not None):
            raise CheckpointMismatchError(f"{path}: metadata victims={victims!r} must list two or more distinct agent "
                                          f"indices, the first victim={meta['victim']}, with no step budget")
    cells = meta.get("num_cells")
    if (not isinstance(cells, list) or not cells or len(cells) > 16
            or any(isinstance(c, bool) or not isinstance(c, int) or not 1 <= c <= MAX_LAYER_SIZE for c in cells)):
        raise CheckpointMismatchError(f"{path}: metadata num_cells={cells!r} must be a list of 1 to 16 layer sizes, "
                                      f"each an integer in [1, {MAX_LAYER_SIZE}]")
    with torch.device("meta"):
        network = make_adversary_network(meta["obs_dim"], meta["n_actions"], cells, meta.get("state_dim", 0),
                                         budgeted=adversary_budget(meta) is not None,
                                         heads=len(victims or [meta["victim"]]))
    _check_tensor_shapes(path, network)
    return meta


# ---------------------------------------------------------------- adversaries
ADVERSARY_FORMAT = "torchrl_marl_attack.adversary/1"


@dataclass
class Adversary:
    """A learned target policy's Q-network (OW / OWR) and its metadata."""

    network: torch.nn.Module
    metadata: dict = field(default_factory=dict)

    @property
    def victim(self) -> int:
        return int(self.metadata["victim"])

    @property
    def victims(self) -> list[int]:
        """The agents it picks actions for: ``[victim]``, or a joint adversary's subset (a head per victim)."""
        return [int(v) for v in self.metadata.get("victims", [self.victim])]

    @property
    def state_dim(self) -> int:
        """Size of the global state the adversary also reads (0: the victim's observation only)."""
        return int(self.metadata.get("state_dim", 0))


#: what a budget-trained adversary reads of its budget after the observation and state (attacks.timing.budget_features)
BUDGET_FEATURES = 2


class JointAdversaryNetwork(torch.nn.Module):
    """A joint adversary's Q-network: one TorchRL ``MLP`` torso from the victims' observations (one after
    the other, then the state) to a head of Q-values per victim, ``[*B, heads, n_actions]``.

    The value of a joint action is the sum of its victims' head values (a VDN-style factorisation,
    :class:`~torchrl_marl_attack.objectives.OWRLoss` with actions ``[*B, heads]``), so the best joint
    action is every head's best action: no search over the product of the victims' actions.
    """

    def __init__(self, obs_dim: int, n_actions: int, heads: int, num_cells, state_dim: int = 0):
        super().__init__()
        from torchrl.modules import MLP

        self.heads, self.n_actions = int(heads), int(n_actions)
        self.mlp = MLP(in_features=heads * obs_dim + state_dim, out_features=heads * n_actions,
                       num_cells=list(num_cells))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.mlp(x).unflatten(-1, (self.heads, self.n_actions))


def make_adversary_network(obs_dim: int, n_actions: int, num_cells=(64, 64), state_dim: int = 0,
                           budgeted: bool = False, heads: int = 1) -> torch.nn.Module:
    """The adversary's Q-network: TorchRL's ``MLP`` from the victim's observation (and, with
    ``state_dim > 0``, the global state concatenated after it) to Q-values. ``budgeted`` (trained
    under a step budget, ``timing="learned"``): it also reads :data:`BUDGET_FEATURES` budget features
    and has one more output, "do not attack". ``heads > 1``: a joint adversary of that many victims
    (:class:`JointAdversaryNetwork`).

        >>> make_adversary_network(96, 11, [32], state_dim=10, heads=2)(torch.zeros(3, 202)).shape
        torch.Size([3, 2, 11])
    """
    from torchrl.modules import MLP

    if heads > 1:
        if budgeted:
            raise ValueError("a joint adversary (heads > 1) is trained to act at every step, not under a budget")
        return JointAdversaryNetwork(obs_dim, n_actions, heads, num_cells, state_dim)
    extra = BUDGET_FEATURES if budgeted else 0
    return MLP(in_features=obs_dim + state_dim + extra, out_features=n_actions + int(budgeted),
               num_cells=list(num_cells))


def adversary_budget(meta: dict) -> float | None:
    """The step budget (fraction) an adversary was trained under, None for one trained to act at every step."""
    timing = meta.get("timing")
    return None if not timing else float(timing["fraction"])


def save_adversary(path, network: torch.nn.Module, *, map_name: str, victim: int, obs_dim: int, n_actions: int,
                   num_cells, lambda_: float, team: str, config: dict | None = None, extra: dict | None = None,
                   state_dim: int = 0, enemy_ai: str = "sticky", budget: float | None = None,
                   victims: list[int] | None = None) -> None:
    """Writes an adversary checkpoint (safetensors + metadata), atomically.

    ``state_dim > 0``: the network reads the victim's observation and the global state.
    ``budget``: trained under a step budget (``timing="learned"``), recorded as ``{"timing": {"fraction": f}}``.
    ``victims`` (two or more, ``victim`` the first): a joint adversary, a head per victim (:class:`JointAdversaryNetwork`).
    """
    tensors = {k: v.detach().cpu().contiguous() for k, v in network.state_dict().items()}
    meta = {"format": ADVERSARY_FORMAT, "map": map_name, "enemy_ai": enemy_ai, "victim": int(victim), "obs_dim": int(obs_dim),
            "n_actions": int(n_actions), "num_cells": list(num_cells), "lambda": float(lambda_), "team": team,
            "state_dim": int(state_dim), **({"timing": {"fraction": float(budget)}} if budget is not None else {}),
            **({"victims": [int(v) for v in victims]} if victims is not None and len(victims) > 1 else {}),
            "config": config or {}, "versions": _versions(), **(extra or {})}
    atomic_write(path, lambda tmp: save_file(tensors, tmp, metadata={"adversary": json.dumps(meta)}))


def read_adversary_metadata(path) -> dict:
    """The metadata of an adversary checkpoint, without loading its weights."""
    return read_safetensors_metadata(path, "adversary", ADVERSARY_FORMAT)


def read_checkpoint_metadata(path) -> dict:
    """The metadata of a team or an adversary checkpoint (whichever ``path`` is), without its weights."""
    with safe_open(str(path), framework="pt") as f:
        is_team = "team" in (f.metadata() or {})
    return read_metadata(path) if is_team else read_adversary_metadata(path)


def load_adversary(path, env=None, device="cpu") -> Adversary:
    """Loads an adversary checkpoint; with ``env``, refuses one made for another map or team size."""
    path = str(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no adversary checkpoint at {path}")
    meta = _validated_adversary_meta(read_adversary_metadata(path), path)
    if env is not None:
        problems = []
        if meta["map"] != env.map.name:
            problems.append(f"it was trained on map {meta['map']!r}, the env is {env.map.name!r}")
        if meta["obs_dim"] != env.layout.size or meta["n_actions"] != env.n_actions:
            problems.append(f"sizes ({meta['obs_dim']} obs, {meta['n_actions']} actions) != env's "
                            f"({env.layout.size}, {env.n_actions})")
        outside = [v for v in meta.get("victims", [meta["victim"]]) if v >= env.n_agents]
        if outside:
            problems.append(f"victim {outside[0]} is outside the env's team of {env.n_agents}")
        if problems:
            raise CheckpointMismatchError(f"{path} does not fit this env: " + "; ".join(problems))
        warn_if_other_enemy_ai(meta, env, path)
    if env is not None and meta.get("state_dim", 0) and meta["state_dim"] != env.observation_spec["state"].shape[-1]:
        raise CheckpointMismatchError(f"{path} reads a state of {meta['state_dim']} features, the env's has "
                                      f"{env.observation_spec['state'].shape[-1]}")
    network = make_adversary_network(meta["obs_dim"], meta["n_actions"], meta["num_cells"],
                                     meta.get("state_dim", 0), budgeted=adversary_budget(meta) is not None,
                                     heads=len(meta.get("victims", [meta["victim"]]))).to(device)
    network.load_state_dict(load_file(path, device=str(device)))
    network.eval()
    return Adversary(network=network, metadata=meta)


def load_pretrained_adversary(name: str = "owr_2s3z", env=None, device="cpu") -> Adversary:
    """Loads an adversary shipped with the package, e.g. ``load_pretrained_adversary("owr_2s3z")``."""
    return load_adversary(pretrained_adversary_path(name), env=env, device=device)
