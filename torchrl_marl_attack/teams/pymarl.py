"""Teams trained by pymarl or EPyMARL: their ``agent.th`` (+ ``mixer.th``) files, as a team of the protocol.

pymarl (and EPyMARL, its extension) saves a QMIX / VDN run as ``results/models/<run>/<step>/agent.th``
and ``mixer.th`` (``torch.save(module.state_dict())``) and its config as sacred's
``results/sacred/<id>/config.json``. The agent is ``RNNAgent``: ``fc1`` -> ReLU -> ``GRUCell`` -> ``fc2``
(EPyMARL's ``use_rnn: false``: ``fc1`` -> ReLU -> ``Linear`` -> ReLU -> ``fc2``), shared by the agents,
reading per agent ``[observation, last action one-hot, agent id one-hot]`` (the last two by the config's
``obs_last_action`` / ``obs_agent_id``; the last action is zeros at a battle's first step).

This project's battle writes SMAC's layout (:mod:`torchrl_marl_attack.envs.observations`): on 2s3z the
observation is SMAC's 80 features, then the last action (11) and the agent id (5) as pymarl appends them
(96), and the state SMAC's 120. So a SMAC-trained agent reads the battle's observation as it read
StarCraft's: :func:`load_pymarl_team` puts its weights into this project's
:class:`~torchrl_marl_attack.modules.AgentQNetwork` (the columns of features its config leaves out are
zero; the last action is read as zeros at the first step, as pymarl feeds it) and its ``mixer.th`` into
TorchRL's ``QMixer`` (pymarl's parameter names; :class:`~torchrl_marl_attack.modules.HyperQMixer` for
``hypernet_layers: 2``). The result is a :class:`~torchrl_marl_attack.pretrained.Team`: every attack, the
grid, the adversary training and the defences take it, with the analytic Jacobian of the shipped team.

The battle is not StarCraft II: its units, ranges and damage follow SMAC's unit table, but movement is
point mass without pathing or collisions, the scripted enemy is this project's (not the game's built-in
AI), and the episode limit and reward are SMAC's formulas on these dynamics. A team trained in StarCraft
plays with its own weights here; its win rate measures transfer to these dynamics, not its SMAC win rate.
One input differs from pymarl's on the battle's side: in the step after an agent dies, the battle's
last-action feature of that agent is the no-op, where pymarl's is the action the agent took as it died;
only that dead agent's Q-values (whose one legal action is the no-op) and the mixer's input read it.

Loading never runs code from a file: ``torch.load(weights_only=True)``; configs are read as JSON / YAML
data. The files can also be turned into this project's checkpoint, :func:`convert_pymarl_team`
(``tma import-pymarl``), which every recipe takes as ``team=``.

Example (an untrained pymarl-layout agent, written the way pymarl writes one)::

    >>> import os, tempfile, torch
    >>> d = tempfile.mkdtemp()
    >>> H, n_in, n_act = 64, 96, 11
    >>> agent = {"fc1.weight": torch.randn(H, n_in), "fc1.bias": torch.zeros(H),
    ...          "rnn.weight_ih": torch.randn(3 * H, H), "rnn.weight_hh": torch.randn(3 * H, H),
    ...          "rnn.bias_ih": torch.zeros(3 * H), "rnn.bias_hh": torch.zeros(3 * H),
    ...          "fc2.weight": torch.randn(n_act, H), "fc2.bias": torch.zeros(n_act)}
    >>> torch.save(agent, os.path.join(d, "agent.th"))
    >>> team = load_pymarl_team(os.path.join(d, "agent.th"), map_name="2s3z", mixer_kind="vdn")
    >>> team.n_agents, team.n_actions, team.metadata["source"]["obs_last_action"]
    (5, 11, True)
"""

from __future__ import annotations

import json
import os

import torch

from torchrl_marl_attack.teams.protocol import TeamMismatchError

__all__ = ["load_pymarl_team", "convert_pymarl_team", "export_pymarl_team", "read_pymarl_config", "pymarl_input_features",
           "PYMARL_OPTIONS"]

#: the fields of a pymarl config this adapter reads (everything else in it is ignored)
PYMARL_OPTIONS = ("obs_last_action", "obs_agent_id", "rnn_hidden_dim", "agent", "use_rnn", "mixer",
                  "mixing_embed_dim", "hypernet_layers", "hypernet_embed", "map_name")

_GRU = ("fc1.weight", "fc1.bias", "rnn.weight_ih", "rnn.weight_hh", "rnn.bias_ih", "rnn.bias_hh", "fc2.weight",
        "fc2.bias")
_MLP = ("fc1.weight", "fc1.bias", "rnn.weight", "rnn.bias", "fc2.weight", "fc2.bias")


def read_pymarl_config(config) -> dict:
    """The fields of :data:`PYMARL_OPTIONS` from a pymarl / EPyMARL config: sacred's ``config.json``, a YAML
    file, or a dict (``env_args.map_name`` read as ``map_name``). Read as data, never executed.

        >>> read_pymarl_config({"obs_last_action": False, "env_args": {"map_name": "2s3z"}, "lr": 0.0005})
        {'obs_last_action': False, 'map_name': '2s3z'}
    """
    if config is None:
        return {}
    if isinstance(config, (str, os.PathLike)):
        path = str(config)
        if not os.path.exists(path):
            raise FileNotFoundError(f"no pymarl config at {path}")
        with open(path) as f:
            if path.endswith(".json"):
                data = json.load(f)
            else:
                import yaml

                data = yaml.safe_load(f)
    else:
        data = dict(config)
    if not isinstance(data, dict):
        raise ValueError(f"a pymarl config must be a mapping (sacred's config.json), got {type(data).__name__}")
    out = {k: data[k] for k in PYMARL_OPTIONS if k in data and k != "map_name"}
    env_args = data.get("env_args") or {}
    map_name = data.get("map_name", env_args.get("map_name") if isinstance(env_args, dict) else None)
    if map_name is not None:
        out["map_name"] = map_name
    env = data.get("env")
    if env is not None and env not in ("sc2", "sc2wrapped", "sc2v2"):
        raise ValueError(f"pymarl config env={env!r}: this project's battle plays SMAC maps (env 'sc2'); a team of "
                         f"another env is not a team of the battle")
    return out


def pymarl_input_features(layout, obs_last_action: bool, obs_agent_id: bool) -> list[int]:
    """The battle observation's features a pymarl agent reads, in its input order: SMAC's observation, then
    (``obs_last_action``) the last action one-hot, then (``obs_agent_id``) the agent id one-hot, from
    ``layout`` (:class:`~torchrl_marl_attack.envs.observations.ObservationLayout`, which names them)."""
    names = list(layout.names)
    base = [i for i, n in enumerate(names) if not n.startswith(("last_action/", "agent_id/"))]
    last = [i for i, n in enumerate(names) if n.startswith("last_action/")]
    ids = [i for i, n in enumerate(names) if n.startswith("agent_id/")]
    if (obs_last_action and not last) or (obs_agent_id and not ids):
        raise TeamMismatchError("the env's observation has no last-action / agent-id features for the pymarl "
                                "agent to read; make the env with last_action_obs=True, agent_id_obs=True")
    return base + (last if obs_last_action else []) + (ids if obs_agent_id else [])


def _agent_state(agent, path: str) -> tuple[dict, bool]:
    """The agent's state dict and whether it is recurrent; a clear error for anything but pymarl's RNNAgent."""
    from torchrl_marl_attack.teams.resolve import load_state_dict_file

    state = agent if isinstance(agent, dict) else load_state_dict_file(agent)
    keys = set(state)
    if any(k.startswith("agents.") for k in keys):
        raise TeamMismatchError(f"{path} holds non-shared agents (EPyMARL's rnn_ns: one network per agent); the "
                                f"pymarl adapter loads the shared RNNAgent (agent: rnn), which every agent plays")
    for names, recurrent in ((_GRU, True), (_MLP, False)):
        if keys == set(names):
            return state, recurrent
    raise TeamMismatchError(f"{path} is not a pymarl / EPyMARL RNNAgent state dict: its keys are {sorted(keys)}; "
                            f"expected {list(_GRU)} (GRUCell) or {list(_MLP)} (EPyMARL use_rnn: false)")


def _mixer_options(mixer_state: dict | None, cfg: dict, kind: str | None, path: str | None) -> dict:
    """kind, embed_dim, hypernet_layers, hypernet_embed: from the config where it says, else from the shapes."""
    kind = kind or cfg.get("mixer")
    if kind is None:
        kind = "qmix" if mixer_state else None
    if kind not in ("qmix", "vdn"):
        raise ValueError(f"mixer {kind!r}: the pymarl adapter loads QMIX and VDN teams; valid: ['qmix', 'vdn'] "
                         f"(give mixer=path/to/mixer.th for QMIX, or mixer_kind='vdn')")
    if kind == "vdn":
        if mixer_state:
            raise TeamMismatchError(f"{path} has parameters {sorted(mixer_state)[:4]}, VDN's mixer has none")
        return {"kind": "vdn", "embed_dim": 32, "hypernet_layers": 1, "hypernet_embed": 64}
    if not mixer_state:
        raise ValueError("a QMIX team needs its mixer.th: mixer=path/to/mixer.th")
    layers = 2 if "hyper_w_1.0.weight" in mixer_state else 1
    embed = int(mixer_state["hyper_b_1.weight"].shape[0]) if "hyper_b_1.weight" in mixer_state else None
    hyper = int(mixer_state["hyper_w_1.0.weight"].shape[0]) if layers == 2 else 64
    for name, found in (("hypernet_layers", layers), ("mixing_embed_dim", embed), ("hypernet_embed", hyper)):
        said = cfg.get(name)
        if said is not None and found is not None and int(said) != found and not (name == "hypernet_embed"
                                                                               and layers == 1):
            raise TeamMismatchError(f"the config says {name}={said}, {path} has {found}")
    if embed is None:
        raise TeamMismatchError(f"{path} is not a pymarl QMixer state dict (no hyper_b_1.weight); its keys: "
                                f"{sorted(mixer_state)[:8]}")
    return {"kind": "qmix", "embed_dim": embed, "hypernet_layers": layers, "hypernet_embed": hyper}


def _flags(n_inputs: int, base: int, n_actions: int, n_agents: int, cfg: dict, given: dict, path: str) -> tuple:
    """(obs_last_action, obs_agent_id): as given or configured, else the one combination whose input size is
    the agent's; a clear error naming the sizes otherwise."""
    sizes = {(la, aid): base + (n_actions if la else 0) + (n_agents if aid else 0)
             for la in (True, False) for aid in (True, False)}
    flags = {}
    for name in ("obs_last_action", "obs_agent_id"):
        if given.get(name) is not None and cfg.get(name) is not None and bool(given[name]) != bool(cfg[name]):
            raise ValueError(f"{name}={given[name]} given, the pymarl config says {cfg[name]}")
        value = given.get(name) if given.get(name) is not None else cfg.get(name)
        if value is not None:
            flags[name] = bool(value)
    fits = [k for k, size in sizes.items() if size == n_inputs
            and all(flags.get(n, v) == v for n, v in zip(("obs_last_action", "obs_agent_id"), k))]
    table = ", ".join(f"obs_last_action={la}, obs_agent_id={aid}: {s}" for (la, aid), s in sizes.items())
    if not fits:
        said = f" with {flags}" if flags else ""
        raise TeamMismatchError(f"{path}: fc1 reads {n_inputs} inputs; the map's observation{said} gives none of "
                                f"that ({base} observation features + {n_actions} last action + {n_agents} agent "
                                f"id; {table})")
    if len(fits) > 1:
        raise ValueError(f"{path}: {n_inputs} inputs fit {fits} (obs_last_action, obs_agent_id); give the "
                         f"config (config=.../config.json) or obs_last_action= / obs_agent_id=")
    return fits[0]


def load_pymarl_team(agent, mixer=None, *, config=None, map_name: str | None = None,
                     obs_last_action: bool | None = None, obs_agent_id: bool | None = None,
                     mixer_kind: str | None = None, enemy_ai: str | None = None, label: str | None = None,
                     task: str | None = None, device="cpu"):
    """A pymarl / EPyMARL QMIX or VDN team as a :class:`~torchrl_marl_attack.pretrained.Team` (see the module
    docstring).

    Args:
        agent: ``agent.th`` (a path; or its state dict).
        mixer: ``mixer.th`` for QMIX (a path or a state dict); none for VDN.
        config: the run's config (sacred's ``config.json``, a YAML file or a dict): ``obs_last_action``,
            ``obs_agent_id``, ``mixer``, ``mixing_embed_dim``, ``hypernet_layers``, ``env_args.map_name``.
        map_name: the SMAC map (``"2s3z"``), where the config does not say.
        obs_last_action, obs_agent_id: the input flags, where the config does not say (default: the one
            combination whose input size is the agent's).
        mixer_kind: ``"qmix"`` or ``"vdn"``, where the config does not say (default: ``"qmix"`` with a mixer).
        enemy_ai: the scripted enemy it is to meet (default: the battle's default); recorded in its metadata.
        label: how summaries name it (default: the agent file).
        task: where it plays: this project's battle of ``map_name`` (None, the default) or StarCraft II's,
            ``"smacv2:<map>"`` (TorchRL's ``SMACv2Env``; :mod:`~torchrl_marl_attack.envs.smac`).
        device: where its networks live.
    """
    from torchrl_marl_attack.envs.tasks import make_task_env
    from torchrl_marl_attack.modules import AgentQNetwork, make_mixer
    from torchrl_marl_attack.pretrained import Team
    from torchrl_marl_attack.teams.resolve import load_state_dict_file

    agent_path = "agent.th" if isinstance(agent, dict) else str(agent)
    mixer_path = None if mixer is None or isinstance(mixer, dict) else str(mixer)
    cfg = read_pymarl_config(config)
    if task is not None and not (isinstance(task, str) and task.startswith("smacv2:") and len(task) > 7):
        raise ValueError(f"task={task!r}: a pymarl team plays this project's battle (task=None) or StarCraft II's, "
                         f"'smacv2:<map>' (e.g. 'smacv2:2s3z')")
    if task is not None and map_name is None and cfg.get("map_name") is None:
        map_name = task.split(":", 1)[1]
    map_name = _one("map_name", map_name, cfg.get("map_name"))
    if map_name is None:
        raise ValueError("which SMAC map the team plays: map_name='2s3z' (or a config with env_args.map_name)")
    if cfg.get("agent") not in (None, "rnn"):
        raise TeamMismatchError(f"pymarl config agent={cfg['agent']!r}: the adapter loads the shared RNNAgent "
                                f"(agent: rnn)")
    state, recurrent = _agent_state(agent, agent_path)
    if cfg.get("use_rnn") is not None and bool(cfg["use_rnn"]) != recurrent:
        raise TeamMismatchError(f"the config says use_rnn={cfg['use_rnn']}, {agent_path} has "
                                f"{'a GRUCell' if recurrent else 'no GRUCell'}")
    mixer_state = None
    if mixer is not None:
        mixer_state = mixer if isinstance(mixer, dict) else load_state_dict_file(mixer)
    mix = _mixer_options(mixer_state, cfg, mixer_kind, mixer_path)
    from torchrl_marl_attack.envs.maps import MAPS

    # the sizes and the layout (SMAC's, the battle's on the maps it has); no battle is played
    env = make_task_env(map_name if map_name in MAPS else (task or map_name), num_envs=1, seed=0)
    layout, n_agents, n_actions = env.layout, int(env.n_agents), int(env.n_actions)
    state_dim = int(env.observation_spec["state"].shape[-1])
    base = sum(1 for n in layout.names if not n.startswith(("last_action/", "agent_id/")))
    hidden, n_inputs = (int(v) for v in state["fc1.weight"].shape)
    if cfg.get("rnn_hidden_dim") is not None and int(cfg["rnn_hidden_dim"]) != hidden:
        raise TeamMismatchError(f"the config says rnn_hidden_dim={cfg['rnn_hidden_dim']}, {agent_path} has {hidden}")
    if int(state["fc2.weight"].shape[0]) != n_actions:
        raise TeamMismatchError(f"{agent_path} scores {int(state['fc2.weight'].shape[0])} actions, map {map_name!r} "
                                f"has {n_actions}")
    la, aid = _flags(n_inputs, base, n_actions, n_agents, cfg,
                     {"obs_last_action": obs_last_action, "obs_agent_id": obs_agent_id}, agent_path)
    features = pymarl_input_features(layout, la, aid)
    last = [i for i, n in enumerate(layout.names) if n.startswith("last_action/")]
    qnet = AgentQNetwork(obs_dim=layout.size, n_actions=n_actions, n_agents=n_agents, hidden_size=hidden,
                         recurrent=recurrent, init_blank=(min(last), max(last) + 1) if la else None)
    fc1 = torch.zeros(hidden, layout.size, dtype=state["fc1.weight"].dtype)
    fc1[:, features] = state["fc1.weight"]  # the features the config leaves out are read with weight zero
    mapped = {"fc1.weight": fc1, "fc1.bias": state["fc1.bias"], "fc2.weight": state["fc2.weight"],
              "fc2.bias": state["fc2.bias"]}
    if recurrent:  # GRUCell and nn.GRU: the same gates (r, z, n) in the same order
        mapped.update({f"rnn.{k}_l0": state[f"rnn.{k}"] for k in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")})
    else:
        mapped.update({"rnn.0.weight": state["rnn.weight"], "rnn.0.bias": state["rnn.bias"]})
    from torchrl_marl_attack.teams.resolve import _load_into

    _load_into(qnet, mapped, agent_path)
    mixer_module = make_mixer(mix["kind"], n_agents=n_agents, state_dim=state_dim, embed_dim=mix["embed_dim"],
                              hypernet_layers=mix["hypernet_layers"], hypernet_embed=mix["hypernet_embed"])
    if mix["kind"] == "qmix":
        stored_dim = int(mixer_state["hyper_b_1.weight"].shape[1])
        if stored_dim != state_dim:
            raise TeamMismatchError(f"{mixer_path}: its hypernetworks read a state of {stored_dim}, map {map_name!r} "
                                    f"has {state_dim}")
        _load_into(mixer_module.module, mixer_state, mixer_path or "mixer.th")
    from torchrl_marl_attack.envs import BattleConfig

    from torchrl_marl_attack.pretrained import FORMAT

    meta = {"format": FORMAT, "map": task or map_name,
            **({"task": {"name": task, "max_steps": None, "kwargs": {}}} if task else {}),
            "enemy_ai": enemy_ai or BattleConfig().enemy_ai,
            "qnet": qnet.config(),
            "mixer": {"kind": mix["kind"], "state_dim": state_dim, "embed_dim": mix["embed_dim"],
                      **({"hypernet_layers": 2, "hypernet_embed": mix["hypernet_embed"]}
                         if mix["hypernet_layers"] == 2 else {})},
            "source": {"format": "pymarl", "agent": agent_path, "mixer": mixer_path, "obs_last_action": la,
                       "obs_agent_id": aid, "recurrent": recurrent, "hypernet_layers": mix["hypernet_layers"]}}
    qnet.eval().to(device)
    mixer_module.eval().to(device)
    return Team(qnet=qnet, mixer=mixer_module, metadata=meta, label=label or agent_path)


def _one(name, given, configured):
    if given is not None and configured is not None and given != configured:
        raise ValueError(f"{name}={given!r} given, the pymarl config says {configured!r}")
    return given if given is not None else configured


def convert_pymarl_team(agent, mixer=None, *, output, **options) -> str:
    """:func:`load_pymarl_team`'s team written as this project's checkpoint (safetensors, atomically), which
    every recipe and ``team=`` take; the pymarl files and flags are kept in its metadata (``"source"``).
    Returns ``output``."""
    from torchrl_marl_attack.pretrained import save_team

    team = load_pymarl_team(agent, mixer, **options)
    meta = team.metadata
    save_team(output, team.qnet, team.mixer, map_name=meta["map"], mixer_kind=meta["mixer"]["kind"],
              state_dim=meta["mixer"]["state_dim"], mixer_embed_dim=meta["mixer"]["embed_dim"],
              enemy_ai=meta["enemy_ai"], hypernet_layers=meta["mixer"].get("hypernet_layers", 1),
              hypernet_embed=meta["mixer"].get("hypernet_embed", 64), extra={"source": meta["source"]})
    return str(output)


def export_pymarl_team(team, folder) -> dict:
    """This project's team (a :class:`~torchrl_marl_attack.pretrained.Team` or its checkpoint) written the way
    pymarl writes a run: ``agent.th`` (``RNNAgent``: ``fc1``, ``rnn`` a ``GRUCell``, ``fc2``), ``mixer.th``
    (QMIX; VDN has none) and ``config.json`` (the input flags, the mixer, ``env_args.map_name``), for
    pymarl / EPyMARL (or StarCraft II through them) to load; :func:`load_pymarl_team` reads them back.
    Each file is written atomically. Returns the paths written.

    The agent reads the battle's whole observation, as pymarl's ``obs_last_action: true`` and
    ``obs_agent_id: true`` feed it; at a battle's first step pymarl feeds a zero last action where this
    battle's observation has the no-op, so the exported team's first step is pymarl's, not this project's.
    """
    from torchrl_marl_attack.pretrained import load_team
    from torchrl_marl_attack.utils import atomic_write

    if isinstance(team, (str, os.PathLike)):
        from torchrl_marl_attack.pretrained import resolve_team_path

        team = load_team(resolve_team_path(str(team)))
    qnet, meta = team.qnet, team.metadata
    if getattr(qnet, "init_blank", None) is not None or qnet.obs_dim != _full_size(meta["map"]):
        raise ValueError("export_pymarl_team writes this project's own teams (every input read); this team was "
                         "read from pymarl's files: export those")
    state = {"fc1.weight": qnet.fc1.weight, "fc1.bias": qnet.fc1.bias, "fc2.weight": qnet.fc2.weight,
             "fc2.bias": qnet.fc2.bias}
    if qnet.recurrent:
        state.update({f"rnn.{k}": getattr(qnet.rnn, f"{k}_l0") for k in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")})
    else:
        state.update({"rnn.weight": qnet.rnn[0].weight, "rnn.bias": qnet.rnn[0].bias})
    state = {k: v.detach().cpu().clone() for k, v in state.items()}
    mix = meta["mixer"]
    config = {"agent": "rnn", "use_rnn": bool(qnet.recurrent), "rnn_hidden_dim": qnet.hidden_size,
              "obs_last_action": True, "obs_agent_id": True, "mixer": mix["kind"], "mixing_embed_dim": mix["embed_dim"],
              "hypernet_layers": mix.get("hypernet_layers", 1), "hypernet_embed": mix.get("hypernet_embed", 64),
              "env": "sc2", "env_args": {"map_name": meta["map"]}}
    os.makedirs(str(folder), exist_ok=True)
    paths = {"agent": os.path.join(str(folder), "agent.th"), "config": os.path.join(str(folder), "config.json")}
    atomic_write(paths["agent"], lambda tmp: torch.save(state, tmp))
    if mix["kind"] == "qmix":
        paths["mixer"] = os.path.join(str(folder), "mixer.th")
        mixer_state = {k: v.detach().cpu().clone() for k, v in team.mixer.module.state_dict().items()}
        atomic_write(paths["mixer"], lambda tmp: torch.save(mixer_state, tmp))

    def write_config(tmp):
        with open(tmp, "w") as f:
            json.dump(config, f, indent=2)

    atomic_write(paths["config"], write_config)
    return paths


def _full_size(map_name: str) -> int:
    from torchrl_marl_attack.envs.tasks import make_task_env

    return int(make_task_env(map_name, num_envs=1, seed=0).layout.size)


def main(argv=None) -> int:
    """``tma import-pymarl``: a pymarl / EPyMARL run's files as this project's team checkpoint
    (:func:`convert_pymarl_team`); prints what it read and where it wrote."""
    import argparse

    parser = argparse.ArgumentParser(prog="tma import-pymarl", description=convert_pymarl_team.__doc__.split("\n")[0])
    parser.add_argument("--agent", required=True, help="agent.th (pymarl's results/models/<run>/<step>/agent.th)")
    parser.add_argument("--mixer", help="mixer.th (QMIX)")
    parser.add_argument("--config", help="the run's config.json (sacred: results/sacred/<id>/config.json)")
    parser.add_argument("--map", dest="map_name", help="the SMAC map, where the config does not say (2s3z)")
    parser.add_argument("--mixer-kind", choices=["qmix", "vdn"], help="where the config does not say")
    for flag in ("obs-last-action", "obs-agent-id"):
        parser.add_argument(f"--{flag}", choices=["true", "false"], help="where the config does not say")
    parser.add_argument("--out", required=True, help="the team checkpoint to write (.safetensors)")
    args = parser.parse_args(argv)
    flags = {name: (None if value is None else value == "true")
             for name, value in (("obs_last_action", args.obs_last_action), ("obs_agent_id", args.obs_agent_id))}
    out = convert_pymarl_team(args.agent, args.mixer, output=args.out, config=args.config, map_name=args.map_name,
                              mixer_kind=args.mixer_kind, **flags)
    from torchrl_marl_attack.pretrained import read_metadata

    meta = read_metadata(out)
    src = meta["source"]
    print(f"wrote {out}: map {meta['map']}, {meta['mixer']['kind']} (hypernet layers {src['hypernet_layers']}), "
          f"{'GRU' if src['recurrent'] else 'MLP'} agent, obs_last_action={src['obs_last_action']}, "
          f"obs_agent_id={src['obs_agent_id']}; use it as team={out}")
    return 0


def _format_metadata(data: dict) -> dict:
    """The pymarl form's task, from its data: StarCraft II's (``task: smacv2:<map>``) or the battle's map."""
    task = data.get("task")
    if isinstance(task, str) and task.startswith("smacv2:") and len(task) > 7:
        return {"map": task, "task": {"name": task, "max_steps": None, "kwargs": {}}}
    if task is not None:
        raise ValueError(f"a pymarl team's task is 'smacv2:<map>' (StarCraft II) or none (the battle), got {task!r}")
    map_name = data.get("map_name") or read_pymarl_config(data.get("config")).get("map_name")
    if not map_name:
        raise ValueError("a pymarl team needs the SMAC map it plays: map_name: 2s3z (or a config with "
                         "env_args.map_name)")
    from torchrl_marl_attack.envs.maps import get_map

    get_map(map_name)  # an unknown map is refused here, naming the valid ones
    return {"map": map_name}


def _format_load(data: dict, device):
    return load_pymarl_team(**{k: v for k, v in data.items() if k != "format"}, device=device)


from torchrl_marl_attack.teams.resolve import TeamFormat, register_team_format  # noqa: E402 (resolve reads this module lazily)

register_team_format(TeamFormat(
    name="pymarl",
    fields=("agent", "mixer", "config", "map_name", "obs_last_action", "obs_agent_id", "mixer_kind", "enemy_ai",
            "task"),
    required=("agent",), files=("agent", "mixer", "config"), metadata=_format_metadata, load=_format_load,
    describe={"agent": "path/to/agent.th"}))
