"""Teams trained by BenchMARL, through an exported policy file (never a pickle).

BenchMARL 1.5.2 declares ``torchrl>=0.10,<0.12``; beside this project's torchrl 0.15 it does not import
(``pip install --no-deps benchmarl==1.5.2``: ``from benchmarl.experiment import Experiment`` fails on
``torchrl.collectors.SyncDataCollector``, which torchrl 0.15 no longer has). So the policy crosses as
data: ``examples/benchmarl_export.py``, run in BenchMARL's own environment, reads an experiment's
checkpoint and writes

* ``policy.safetensors``: the state dict of the policy's ``MultiAgentMLP`` (BenchMARL's ``Mlp`` model);
* ``policy.json``: ``{"format": EXPORT_FORMAT, "model": {MultiAgentMLP's arguments}, "in_key", "out_key",
  "group", "kind" ("policy": logits, or "value": Q-values), "task": {"name": "vmas:<scenario>",
  "max_steps", "kwargs"}, "algorithm", "versions", "evaluation"}`` (``evaluation``: BenchMARL's own
  deterministic return on the episodes it names, for the clean cell to be checked against).

:func:`load_benchmarl_team` builds the same ``MultiAgentMLP`` here, loads the weights (safetensors) and
wraps it as a :class:`~torchrl_marl_attack.teams.TorchRLTeam` (its deterministic action: the highest
logit or Q-value, as BenchMARL's evaluation with ``evaluation_deterministic_actions``); the team card
form is ``{format: benchmarl, export: path/to/policy.json}``.

Example (a file of the exporter's format, written here by hand)::

    >>> import json, os, tempfile, torch
    >>> from safetensors.torch import save_file
    >>> from torchrl.modules import MultiAgentMLP
    >>> d = tempfile.mkdtemp()
    >>> model = {"n_agent_inputs": 18, "n_agent_outputs": 9, "n_agents": 3, "centralized": False,
    ...          "share_params": True, "depth": 2, "num_cells": [32, 32], "activation_class": "Tanh"}
    >>> mlp = MultiAgentMLP(**{**model, "activation_class": torch.nn.Tanh})
    >>> save_file({k: v.contiguous() for k, v in mlp.state_dict().items()}, os.path.join(d, "policy.safetensors"))
    >>> spec = {"format": EXPORT_FORMAT, "model": model, "group": "agents", "in_key": ["agents", "observation"],
    ...         "out_key": ["agents", "logits"], "kind": "policy", "algorithm": "mappo",
    ...         "task": {"name": "vmas:navigation", "max_steps": 100, "kwargs": {"n_agents": 3}}}
    >>> with open(os.path.join(d, "policy.json"), "w") as f:
    ...     json.dump(spec, f)
    >>> team = load_benchmarl_team(os.path.join(d, "policy.json"))
    >>> team.score_key, team.metadata["map"]
    (('agents', 'logits'), 'vmas:navigation')
"""

from __future__ import annotations

import json
import os

import torch

from torchrl_marl_attack.teams.protocol import TeamMismatchError

__all__ = ["EXPORT_FORMAT", "load_benchmarl_team", "read_benchmarl_export", "ACTIVATIONS"]

#: the version of the exporter's file format; another one is refused by name
EXPORT_FORMAT = "torchrl_marl_attack.benchmarl_policy/1"
#: the activations a policy file may name (``torch.nn`` classes, by name: nothing is imported from the file)
ACTIVATIONS = ("Tanh", "ReLU", "ELU", "LeakyReLU", "GELU", "SiLU", "Sigmoid", "Identity")

_MODEL_FIELDS = ("n_agent_inputs", "n_agent_outputs", "n_agents", "centralized", "share_params", "depth",
                 "num_cells", "activation_class")
_FIELDS = ("format", "model", "group", "in_key", "out_key", "kind", "task", "algorithm", "versions", "evaluation",
           "weights")


def read_benchmarl_export(path) -> dict:
    """The exporter's ``policy.json``, checked as data (format version, fields, activation, task) before
    anything is built; ``weights`` resolved beside it (default ``policy.safetensors``)."""
    path = str(path)
    if os.path.isdir(path):
        path = os.path.join(path, "policy.json")
    if not os.path.exists(path):
        raise FileNotFoundError(f"no BenchMARL export at {path} (examples/benchmarl_export.py writes policy.json)")
    with open(path) as f:
        try:
            data = json.load(f)
        except json.JSONDecodeError as err:
            raise ValueError(f"{path} is not JSON ({err})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path} must hold a JSON object, got {type(data).__name__}")
    if data.get("format") != EXPORT_FORMAT:
        raise ValueError(f"{path}: export format {data.get('format')!r}; this version reads {EXPORT_FORMAT!r} "
                         f"(export again with this version's examples/benchmarl_export.py)")
    unknown = sorted(set(data) - set(_FIELDS))
    if unknown:
        raise ValueError(f"{path}: unknown field(s) {unknown}; valid: {list(_FIELDS)}")
    model = data.get("model")
    if not isinstance(model, dict) or sorted(model) != sorted(_MODEL_FIELDS):
        raise ValueError(f"{path}: model must have exactly {list(_MODEL_FIELDS)}, got "
                         f"{sorted(model) if isinstance(model, dict) else model!r}")
    if model["activation_class"] not in ACTIVATIONS:
        raise ValueError(f"{path}: activation_class {model['activation_class']!r}; valid: {list(ACTIVATIONS)}")
    if data.get("kind") not in ("policy", "value"):
        raise ValueError(f"{path}: kind {data.get('kind')!r}; valid: ['policy', 'value']")
    task = data.get("task")
    if not isinstance(task, dict) or not isinstance(task.get("name"), str):
        raise ValueError(f"{path}: task must be {{name, max_steps, kwargs}}, got {task!r}")
    for key in ("in_key", "out_key"):
        if not isinstance(data.get(key), (list, str)):
            raise ValueError(f"{path}: {key} must be a key (a list of strings), got {data.get(key)!r}")
    weights = data.get("weights") or "policy.safetensors"
    data["weights"] = weights if os.path.isabs(weights) else os.path.join(os.path.dirname(os.path.abspath(path)),
                                                                          weights)
    if not os.path.exists(data["weights"]):
        raise FileNotFoundError(f"{path}: its weights {data['weights']} are missing")
    data["path"] = path
    return data


def load_benchmarl_team(export, label: str | None = None):
    """The exported BenchMARL policy (``policy.json`` or its folder) as a
    :class:`~torchrl_marl_attack.teams.TorchRLTeam` playing the task it was trained on."""
    from safetensors.torch import load_file
    from tensordict.nn import TensorDictModule
    from torchrl.modules import MultiAgentMLP

    from torchrl_marl_attack.teams.resolve import _load_into
    from torchrl_marl_attack.teams.torchrl_team import TorchRLTeam

    data = read_benchmarl_export(export)
    model = dict(data["model"])
    model["activation_class"] = getattr(torch.nn, model["activation_class"])
    mlp = MultiAgentMLP(**model)
    _load_into(mlp, load_file(data["weights"]), data["weights"])

    def key(k):
        return k if isinstance(k, str) else tuple(k)

    module = TensorDictModule(mlp, in_keys=[key(data["in_key"])], out_keys=[key(data["out_key"])])
    group = data.get("group") or "agents"
    out = key(data["out_key"])
    expected = (group, "logits") if data["kind"] == "policy" else (group, "action_value")
    if out != expected:
        raise TeamMismatchError(f"{data['path']}: a {data['kind']} model writes {expected}, the file says {out}")
    return TorchRLTeam(module, group=group, obs_key=key(data["in_key"]), task=data["task"],
                       label=label or f"benchmarl:{data.get('algorithm', '?')}:{data['path']}")


def _format_metadata(data: dict) -> dict:
    from torchrl_marl_attack.teams.torchrl_team import TorchRLTeam

    return TorchRLTeam._metadata(read_benchmarl_export(data["export"])["task"])


def _digested(data: dict) -> list:
    export = read_benchmarl_export(data["export"])
    return [export["path"], export["weights"]]


from torchrl_marl_attack.teams.resolve import TeamFormat, register_team_format  # noqa: E402 (resolve reads this module lazily)


class _BenchMARLFormat(TeamFormat):
    def digested(self, data: dict) -> list:  # the policy file and its weights
        return _digested(data)


register_team_format(_BenchMARLFormat(
    name="benchmarl", fields=("export",), required=("export",), files=("export",), metadata=_format_metadata,
    load=lambda data, device: load_benchmarl_team(data["export"]).to(device),
    describe={"export": "path/to/policy.json (examples/benchmarl_export.py)"}))
