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

from torchrl_marl_attack.registry import Registry
from torchrl_marl_attack.teams.protocol import TeamMismatchError, TeamProtocol

__all__ = ["TeamSource", "team_source", "as_team", "read_team_card", "load_state_dict_file", "import_factory", "TEAM_FORMS",
           "TeamFormat", "TEAM_FORMAT_REGISTRY", "register_team_format"]

#: the forms of ``team=`` (see the module docstring)
TEAM_FORMS = ("'pretrained:NAME'", "a .safetensors path", "a TeamProtocol", "a TensorDict policy module",
              "{factory, weights, task, ...}", "{format: pymarl, agent, mixer, config}",
              "{format: benchmarl, export}")



@dataclass(frozen=True)
class TeamFormat:
    """A format of another framework's team files, the ``{format: NAME, ...}`` form of ``team=``
    (registered by :func:`register_team_format`; ``pymarl`` and ``benchmarl`` are this package's).

    Attributes:
        name: the ``format`` value.
        fields: the fields its dict may have (besides ``format`` and ``label``).
        required: the fields it must have.
        files: the fields that name files: relative to a team card's folder, their contents digested.
        metadata: ``data -> metadata``: the task it plays (``"map"``, ``"task"``), from the data alone; raises on
            bad data before anything is built.
        load: ``(data, device) -> team``: the team (a :class:`~torchrl_marl_attack.teams.TeamProtocol`), not yet
            checked against an env.
        describe: per field, what it holds (for the errors).
    """

    name: str
    fields: tuple
    required: tuple
    files: tuple
    metadata: Any
    load: Any
    describe: dict = field(default_factory=dict)

    def digested(self, data: dict) -> list:
        """The files of ``data`` whose contents identify the team (a file field may name a file or hold data)."""
        return [data[k] for k in self.files if isinstance(data.get(k), str)]


#: ``format`` -> :class:`TeamFormat` (the other frameworks' team files)
TEAM_FORMAT_REGISTRY = Registry("team format")


def register_team_format(fmt: TeamFormat, overwrite: bool = False) -> TeamFormat:
    """Registers ``fmt``: ``team={format: fmt.name, ...}`` (a dict, a team card, a grid's team list) then reads it.

        >>> "pymarl" in TEAM_FORMAT_REGISTRY and "benchmarl" in TEAM_FORMAT_REGISTRY
        True
    """
    if not isinstance(fmt, TeamFormat):
        raise TypeError(f"register a TeamFormat, got {type(fmt).__name__}")
    return TEAM_FORMAT_REGISTRY.register(fmt.name, fmt, options={k: None for k in fmt.fields}, overwrite=overwrite)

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
        if self.form in TEAM_FORMAT_REGISTRY:
            team = TEAM_FORMAT_REGISTRY.get(self.form).load(self.data, device)
            team.label = self.label
            if env is not None:
                team.check_env(env)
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
        if self.form in TEAM_FORMAT_REGISTRY:
            fmt = TEAM_FORMAT_REGISTRY.get(self.form)
            h = hashlib.sha256(repr(sorted((k, repr(v)) for k, v in self.data.items()
                                           if k != "label" and k not in fmt.files)).encode())
            for ref in fmt.digested(self.data):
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
    task = data.get("task")
    if isinstance(task, dict) and (task.get("kwargs") or {}).get("continuous_actions"):
        from torchrl_marl_attack.teams.continuous import ContinuousTeam

        return ContinuousTeam(module, task=task, label=data.get("label") or data["factory"],
                              **{k: v for k, v in options.items() if k in ("group", "obs_key")})
    return TorchRLTeam(module, mixer=mixer, task=task, label=data.get("label") or data["factory"], **options)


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

    if data.get("format") in TEAM_FORMAT_REGISTRY:  # its files, relative to the card
        for k in TEAM_FORMAT_REGISTRY.get(data["format"]).files:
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
            return _format_source(data, task)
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


def _format_source(data: dict, task) -> TeamSource:
    """A registered team format's form, checked as data (fields, files, the task it plays) before anything is built."""
    name = data["format"]
    if name not in TEAM_FORMAT_REGISTRY:
        raise ValueError(f"team format {name!r} is unknown; valid: {list(TEAM_FORMAT_REGISTRY.names())} (or no "
                         f"format: {{factory, weights, task}})")
    fmt = TEAM_FORMAT_REGISTRY.get(name)
    unknown = sorted(set(data) - {"format", "label", *fmt.fields})
    if unknown:
        raise ValueError(f"a {name} team has unknown field(s) {unknown}; valid: {['format', 'label', *fmt.fields]}")
    if task is not None:
        raise ValueError(f"task= is for a team given as a module; a {name} team names its own")
    for k in fmt.required:
        if not data.get(k):
            raise ValueError(f"a {name} team needs {k}: {fmt.describe.get(k, '...')}")
    for k in fmt.files:
        if isinstance(data.get(k), str) and not os.path.exists(data[k]):
            raise FileNotFoundError(f"{name} team {k} {data[k]!r} not found")
    metadata = fmt.metadata(data)
    return TeamSource(name, metadata, label=data.get("label") or f"{name}:{data[fmt.required[0]]}", data=data)


def as_team(team, env=None, task=None, device="cpu") -> TeamProtocol:
    """Any form of ``team=`` as a team of the protocol, checked against ``env`` where one is given.

        >>> from torchrl_marl_attack.teams import as_team
        >>> as_team("pretrained:qmix_2s3z").n_agents
        5
    """
    return team_source(team, task=task).load(env=env, device=device)
