"""Every accepted form of ``team=``, turned into a team of the protocol.

:func:`team_source` reads what a form says (the task it plays, how to name it, a digest of its
weights) without building anything; :meth:`TeamSource.load` then builds the team for an env
(checked against it, before any battle). The forms:

* ``"pretrained:NAME"`` or a ``.safetensors`` path: this project's QMIX checkpoint
  (:func:`~torchrl_marl_attack.pretrained.load_team`);
* a :class:`~torchrl_marl_attack.teams.TeamProtocol` (for example a
  :class:`~torchrl_marl_attack.teams.TorchRLTeam`): itself;
* a TorchRL / tensordict policy module (a ``TensorDictModuleBase``): a
  :class:`~torchrl_marl_attack.teams.TorchRLTeam` around it, playing ``task``;
* a dict (the recipes' and the grid's form, plain data, so Ray workers and YAML files can hold it),
  or a ``.yaml`` / ``.json`` *team card* holding it (:func:`read_team_card`)::

      {"factory": "my_package.teams:make_policy",   # a function returning the module (your code)
       "weights": "team.pt",                          # its state dict: torch.load(weights_only=True), or .safetensors
       "kwargs": {...},                               # the factory's arguments
       "task": {"name": "vmas:navigation", "max_steps": 100, "kwargs": {"n_agents": 3}},
       "score_key": null, "mixer": null,              # TorchRLTeam's options, where the defaults do not fit
       "label": "my VDN team"}

  ``mixer`` is ``{"factory": ..., "weights": ..., "kwargs": ...}`` of the same form. Loading a
  file never runs code from it: ``torch.load(weights_only=True)`` or safetensors;
* a dict with ``format: pymarl`` (or a card holding it): a pymarl / EPyMARL run's files
  (:func:`~torchrl_marl_attack.teams.load_pymarl_team`, whose arguments are its fields)::

      {"format": "pymarl", "agent": "models/qmix/2000000/agent.th", "mixer": "models/qmix/2000000/mixer.th",
       "config": "sacred/1/config.json"}       # or map_name, obs_last_action, obs_agent_id, mixer_kind

* a dict with ``format: benchmarl``: a BenchMARL policy exported by ``examples/benchmarl_export.py``
  (:func:`~torchrl_marl_attack.teams.benchmarl.load_benchmarl_team`): ``{"format": "benchmarl",
  "export": "exported/policy.json"}``.
"""

from __future__ import annotations

import hashlib
import importlib
import os
from dataclasses import dataclass, field
from typing import Any

import torch

from torchrl_marl_attack.teams.protocol import TeamMismatchError, TeamProtocol

__all__ = ["TeamSource", "team_source", "as_team", "read_team_card", "load_state_dict_file", "import_factory", "TEAM_FORMS"]

#: the forms of ``team=`` (see the module docstring)
TEAM_FORMS = ("'pretrained:NAME'", "a .safetensors path", "a TeamProtocol", "a TensorDict policy module",
              "{factory, weights, task, ...}", "{format: pymarl, agent, mixer, config}",
              "{format: benchmarl, export}")

#: the fields of the pymarl form (load_pymarl_team's arguments)
_PYMARL_FIELDS = ("format", "agent", "mixer", "config", "map_name", "obs_last_action", "obs_agent_id", "mixer_kind",
                  "enemy_ai", "label", "task")

_DICT_FIELDS = ("factory", "weights", "kwargs", "task", "score_key", "mixer", "label", "group", "obs_key",
                "mask_key")


def import_factory(ref: str):
    """The callable ``"package.module:function"`` (or ``"path/to/file.py:function"``) names; a clear error
    for anything else. The factory is the user's own code, imported as such; no file of weights is ever
    unpickled."""
    if not isinstance(ref, str) or ref.count(":") != 1 or not all(ref.split(":")):
        raise ValueError(f"factory must be 'package.module:function' or 'path/to/file.py:function', got {ref!r}")
    module_name, attr = ref.split(":")
    if module_name.endswith(".py"):
        module = _import_file(module_name, ref)
    else:
        try:
            module = importlib.import_module(module_name)
        except ImportError as err:
            raise ValueError(f"factory {ref!r}: module {module_name!r} cannot be imported ({err}); a module of "
                             f"your own is imported from the Python path (PYTHONPATH), or name its file: "
                             f"'path/to/file.py:{attr}'") from None
    fn = module
    for part in attr.split("."):
        if not hasattr(fn, part):
            raise ValueError(f"factory {ref!r}: {module_name!r} has no {attr!r}")
        fn = getattr(fn, part)
    if not callable(fn):
        raise ValueError(f"factory {ref!r} is not callable")
    return fn


def _import_file(path: str, ref: str):
    """The module of a Python file (a factory named by its file), imported once under a name of its path."""
    import importlib.util
    import sys

    full = os.path.abspath(path)
    if not os.path.isfile(full):
        raise ValueError(f"factory {ref!r}: no file {full}")
    name = "_tma_factory_" + hashlib.sha256(full.encode()).hexdigest()[:12]
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, full)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        try:
            spec.loader.exec_module(module)
        except Exception:
            del sys.modules[name]
            raise
    return sys.modules[name]


def load_state_dict_file(path, device="cpu") -> dict:
    """A state dict from ``path`` without running code from it: safetensors, or ``torch.load(weights_only=True)``."""
    path = str(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no weights file at {path}")
    if path.endswith(".safetensors"):
        from safetensors.torch import load_file

        return load_file(path, device=str(device))
    try:
        state = torch.load(path, map_location=device, weights_only=True)
    except Exception as err:
        raise ValueError(f"{path} is not a state dict torch.load(weights_only=True) can read ({type(err).__name__}: "
                         f"{err}); save it with torch.save(module.state_dict(), path)") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(f"{path} holds a {type(state).__name__}, not a state dict (names -> tensors)")
    return state


def _load_into(module: torch.nn.Module, state: dict, path) -> None:
    """``module.load_state_dict(state)``, its mismatches said by name before anything is changed."""
    expected = {k: tuple(v.shape) for k, v in module.state_dict().items()}
    stored = {k: tuple(v.shape) for k, v in state.items()}
    missing, extra = sorted(set(expected) - set(stored)), sorted(set(stored) - set(expected))
    wrong = [f"{k} is {list(stored[k])}, the module's {list(expected[k])}" for k in sorted(set(expected) & set(stored))
             if expected[k] != stored[k]]
    if missing or extra or wrong:
        detail = "; ".join(x for x in (f"missing {missing[:5]}" if missing else "",
                                       f"unexpected {extra[:5]}" if extra else "", ", ".join(wrong[:3])) if x)
        raise TeamMismatchError(f"{path} does not fit the module its factory builds: {detail}")
    module.load_state_dict(state)


def _digest_file(path) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


@dataclass
class TeamSource:
    """One ``team=`` as given, before it is built: what it plays, its name, the digest of its weights.

    Attributes:
        form: ``"checkpoint"`` (this project's file), ``"object"`` (a team or module given in Python) or
            ``"factory"`` (the dict form).
        metadata: the task it plays (``"map"``, ``"task"``), as :func:`~torchrl_marl_attack.pretrained.env_for_team` reads it.
        path: the checkpoint file (form ``"checkpoint"``).
        label: how summaries name it.
        data: the plain-data form (a path or the dict), None for a Python object: what a worker process receives.
    """

    form: str
    metadata: dict
    label: str
    path: str | None = None
    data: Any = None
    obj: Any = None
    options: dict = field(default_factory=dict)

    def load(self, env=None, device="cpu") -> TeamProtocol:
        """The team, checked against ``env`` (keys, sizes, map) where one is given, on ``device``, frozen."""
        if self.form == "checkpoint":
            from torchrl_marl_attack.pretrained import load_team

            team = load_team(self.path, env=env, device=device)
            team.label = self.label
            return team
        if self.form == "benchmarl":
            from torchrl_marl_attack.teams.benchmarl import load_benchmarl_team

            team = load_benchmarl_team(self.data["export"], label=self.label).to(device)
            if env is not None:
                team.check_env(env)
            return team.freeze()
        if self.form == "pymarl":
            from torchrl_marl_attack.pretrained import check_compatible
            from torchrl_marl_attack.teams.pymarl import load_pymarl_team

            team = load_pymarl_team(**{k: v for k, v in self.data.items() if k != "format"}, device=device)
            team.label = self.label
            if env is not None:
                check_compatible(team.metadata, env, self.label)
            return team.freeze()
        if self.form == "object":
            team = self.obj
        else:
            team = _build_from_dict(self.data, device)
        if hasattr(team, "to"):
            team.to(device)
        if env is not None:
            team.check_env(env)
        return team.freeze()

    def n_agents(self) -> int:
        """The team's size: from a checkpoint's metadata, else from its task's env (built, not played)."""
        if self.form == "checkpoint":
            return int(self.metadata["qnet"]["n_agents"])
        from torchrl_marl_attack.pretrained import env_for_team

        return int(env_for_team(self.metadata, num_envs=1).n_agents)

    def digest(self) -> str:
        """SHA-256 of the team's weights: the checkpoint file's, else of the weights files (factory form), else of
        the module's tensors."""
        if self.form == "checkpoint":
            from torchrl_marl_attack.experiments.run import file_digest

            return file_digest(self.path)
        if self.form == "benchmarl":
            from torchrl_marl_attack.teams.benchmarl import read_benchmarl_export

            export = read_benchmarl_export(self.data["export"])
            return hashlib.sha256((_digest_file(export["path"]) + _digest_file(export["weights"])).encode()).hexdigest()
        if self.form == "pymarl":
            h = hashlib.sha256(repr(sorted((k, repr(v)) for k, v in self.data.items()
                                           if k not in ("label", "agent", "mixer", "config"))).encode())
            for ref in (self.data.get("agent"), self.data.get("mixer"), self.data.get("config")):
                if isinstance(ref, str):
                    h.update(_digest_file(ref).encode())
            return h.hexdigest()
        if self.form == "factory":
            h = hashlib.sha256(repr(sorted((k, repr(v)) for k, v in self.data.items() if k != "label")).encode())
            for ref in (self.data.get("weights"), (self.data.get("mixer") or {}).get("weights")):
                if ref:
                    h.update(_digest_file(ref).encode())
            return h.hexdigest()
        return self.obj.fingerprint()


def _task_of(task) -> dict:
    from torchrl_marl_attack.teams.torchrl_team import TorchRLTeam

    return TorchRLTeam._metadata(task)


def _build_from_dict(data: dict, device) -> TeamProtocol:
    from torchrl_marl_attack.teams.torchrl_team import TorchRLTeam

    module = import_factory(data["factory"])(**dict(data.get("kwargs") or {}))
    if data.get("weights"):
        _load_into(module, load_state_dict_file(data["weights"], device="cpu"), data["weights"])
    mixer = data.get("mixer")
    if mixer is not None:
        mixer_ref = mixer
        mixer = import_factory(mixer_ref["factory"])(**dict(mixer_ref.get("kwargs") or {}))
        if mixer_ref.get("weights"):
            _load_into(mixer, load_state_dict_file(mixer_ref["weights"], device="cpu"), mixer_ref["weights"])
    options = {k: data[k] for k in ("score_key", "group", "obs_key", "mask_key") if data.get(k) is not None}
    for k in ("score_key", "obs_key", "mask_key"):
        if k in options and isinstance(options[k], list):
            options[k] = tuple(options[k])
    return TorchRLTeam(module, mixer=mixer, task=data.get("task"), label=data.get("label") or data["factory"],
                       **options)


def read_team_card(path) -> dict:
    """A team card: the dict form of ``team=`` in a YAML or JSON file (read as data: ``yaml.safe_load``), its
    ``weights`` (and the mixer's) relative to the card's folder.

    The recipes take one as ``team=path/to/team.yaml``::

        factory: examples.torchrl_teams:vdn_policy
        weights: policy.pt
        task: {name: "vmas:navigation", max_steps: 100, kwargs: {n_agents: 3}}
    """
    import json

    import yaml

    path = str(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no team card at {path}")
    with open(path) as f:
        data = json.load(f) if path.endswith(".json") else yaml.safe_load(f)
    if not isinstance(data, dict):
        raise ValueError(f"team card {path} must hold a mapping (factory, weights, task, ...), got "
                         f"{type(data).__name__}")
    here = os.path.dirname(os.path.abspath(path))

    def local(ref):
        return ref if ref is None or os.path.isabs(str(ref)) else os.path.join(here, str(ref))

    if data.get("format") in ("pymarl", "benchmarl"):  # its files, relative to the card
        for k in ("agent", "mixer", "config", "export"):
            if isinstance(data.get(k), str):
                data[k] = local(data[k])
        data.setdefault("label", path)
        return data
    data["weights"] = local(data.get("weights"))
    factory = data.get("factory")
    if isinstance(factory, str) and factory.count(":") == 1 and factory.split(":")[0].endswith(".py"):
        file, attr = factory.split(":")
        data["factory"] = f"{local(file)}:{attr}"
    if isinstance(data.get("mixer"), dict):
        data["mixer"] = {**data["mixer"], "weights": local(data["mixer"].get("weights"))}
    data.setdefault("label", path)
    return data


def team_source(team, task=None) -> TeamSource:
    """The :class:`TeamSource` of any form of ``team=`` (see the module docstring); ``task`` names the task
    of a team given as a Python module (a name or ``{"name", "max_steps", "kwargs"}``)."""
    from tensordict.nn import TensorDictModuleBase

    from torchrl_marl_attack.teams.torchrl_team import TorchRLTeam

    if isinstance(team, os.PathLike):
        team = str(team)
    if isinstance(team, str) and team.endswith((".yaml", ".yml", ".json")):
        team = read_team_card(team)
    if isinstance(team, str):
        from torchrl_marl_attack.pretrained import read_checkpoint_metadata, read_metadata, resolve_team_path

        if task is not None:
            raise ValueError(f"task= is for a team given as a module; checkpoint {team!r} names its own task")
        path = resolve_team_path(team)
        try:
            meta = read_metadata(path)
        except Exception as err:
            kind = ""
            try:
                read_checkpoint_metadata(path)
                kind = " (it is an adversary checkpoint)"
            except Exception:
                pass
            raise ValueError(f"team {team!r} is not a torchrl_marl_attack team checkpoint{kind} ({err}); a team "
                             f"trained elsewhere is given as a module (team=policy, task=...) or as "
                             f"{{factory, weights, task}} (torchrl_marl_attack.teams)") from None
        return TeamSource("checkpoint", meta, label=team, path=path, data=team)
    if isinstance(team, TeamProtocol):
        if task is not None and getattr(team, "metadata", None):
            raise ValueError("task= is for a team given as a module; this team names its own task")
        if task is not None:
            team.metadata = _task_of(task)
        if not getattr(team, "metadata", None):
            raise ValueError(f"team {team.label!r} names no task: give task=... (e.g. 'vmas:navigation' with "
                             f"max_steps and kwargs)")
        return TeamSource("object", team.metadata, label=team.label, obj=team)
    if isinstance(team, TensorDictModuleBase):
        if task is None:
            raise ValueError("a team given as a module needs the task it plays: task='vmas:navigation' (or "
                             "{'name': ..., 'max_steps': ..., 'kwargs': {...}}, as make_task_env takes them)")
        obj = TorchRLTeam(team, task=task)
        return TeamSource("object", obj.metadata, label=obj.label, obj=obj)
    if isinstance(team, dict) or hasattr(team, "keys"):
        data = {k: team[k] for k in team.keys()}
        try:  # an OmegaConf node: plain containers
            from omegaconf import OmegaConf

            data = {k: (OmegaConf.to_container(v, resolve=True) if OmegaConf.is_config(v) else v)
                    for k, v in data.items()}
        except ImportError:
            pass
        if "format" in data:
            return _pymarl_source(data, task)
        unknown = sorted(set(data) - set(_DICT_FIELDS))
        if unknown:
            raise ValueError(f"team has unknown field(s) {unknown}; valid: {list(_DICT_FIELDS)}")
        if "factory" not in data:
            raise ValueError("a team given as a dict needs factory: 'package.module:function' (and weights, task)")
        if task is not None:
            data["task"] = task
        if data.get("task") is None:
            raise ValueError("a team given as a dict needs task: {name, max_steps, kwargs}")
        import_factory(data["factory"])  # an unknown factory is refused here, before any battle
        for ref in (data.get("weights"), (data.get("mixer") or {}).get("weights")):
            if ref and not os.path.exists(str(ref)):
                raise FileNotFoundError(f"team weights {ref!r} not found")
        return TeamSource("factory", _task_of(data["task"]), label=data.get("label") or data["factory"], data=data)
    raise TypeError(f"team must be one of {list(TEAM_FORMS)}, got {type(team).__name__}")


def _pymarl_source(data: dict, task) -> TeamSource:
    """The pymarl form, checked as data (fields, files, map) before anything is built."""
    from torchrl_marl_attack.teams.pymarl import read_pymarl_config

    if data["format"] == "benchmarl":
        return _benchmarl_source(data, task)
    if data["format"] != "pymarl":
        raise ValueError(f"team format {data['format']!r} is unknown; valid: ['pymarl', 'benchmarl'] (or no "
                         f"format: {{factory, weights, task}})")
    unknown = sorted(set(data) - set(_PYMARL_FIELDS))
    if unknown:
        raise ValueError(f"a pymarl team has unknown field(s) {unknown}; valid: {list(_PYMARL_FIELDS)}")
    if task is not None:
        raise ValueError("task= is for a team given as a module; a pymarl team names its own (task: smacv2:<map>)")
    if not data.get("agent"):
        raise ValueError("a pymarl team needs agent: path/to/agent.th")
    for k in ("agent", "mixer", "config"):
        if isinstance(data.get(k), str) and not os.path.exists(data[k]):
            raise FileNotFoundError(f"pymarl team {k} {data[k]!r} not found")
    task = data.get("task")
    map_name = data.get("map_name") or read_pymarl_config(data.get("config")).get("map_name")
    if isinstance(task, str) and task.startswith("smacv2:"):
        return TeamSource("pymarl", {"map": task, "task": {"name": task, "max_steps": None, "kwargs": {}}},
                          label=data.get("label") or str(data["agent"]), data=data)
    if task is not None:
        raise ValueError(f"a pymarl team's task is 'smacv2:<map>' (StarCraft II) or none (the battle), got {task!r}")
    if not map_name:
        raise ValueError("a pymarl team needs the SMAC map it plays: map_name: 2s3z (or a config with "
                         "env_args.map_name)")
    from torchrl_marl_attack.envs.maps import get_map

    get_map(map_name)  # an unknown map is refused here, naming the valid ones
    return TeamSource("pymarl", {"map": map_name}, label=data.get("label") or str(data["agent"]), data=data)


def _benchmarl_source(data: dict, task) -> TeamSource:
    """The BenchMARL form, its export checked as data before anything is built."""
    from torchrl_marl_attack.teams.benchmarl import read_benchmarl_export

    unknown = sorted(set(data) - {"format", "export", "label"})
    if unknown:
        raise ValueError(f"a benchmarl team has unknown field(s) {unknown}; valid: ['format', 'export', 'label']")
    if task is not None:
        raise ValueError("task= is for a team given as a module; a BenchMARL export names its task")
    if not data.get("export"):
        raise ValueError("a benchmarl team needs export: path/to/policy.json (examples/benchmarl_export.py)")
    export = read_benchmarl_export(data["export"])
    return TeamSource("benchmarl", _task_of(export["task"]), label=data.get("label") or f"benchmarl:{data['export']}",
                      data=data)


def as_team(team, env=None, task=None, device="cpu") -> TeamProtocol:
    """Any form of ``team=`` as a team of the protocol, checked against ``env`` where one is given.

        >>> from torchrl_marl_attack.teams import as_team
        >>> as_team("pretrained:qmix_2s3z").n_agents
        5
    """
    return team_source(team, task=task).load(env=env, device=device)
