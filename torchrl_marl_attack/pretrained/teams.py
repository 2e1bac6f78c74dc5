"""Team checkpoints: the agent Q-network and the mixer, saved, checked against the env and loaded (:class:`Team`)."""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass, field

import torch
from safetensors.torch import load_file, save_file

from torchrl_marl_attack.modules.qnet import AgentQNetwork, make_mixer, make_team_policy, team_env, team_env_transforms
from torchrl_marl_attack.teams.protocol import TeamProtocol, state_fingerprint
from torchrl_marl_attack.utils import atomic_write
from torchrl_marl_attack.pretrained.checkpoint import CheckpointMismatchError, _check_tensor_shapes, _field, _versions, read_safetensors_metadata
from torchrl_marl_attack.pretrained.manifest import pretrained_path


FORMAT = "torchrl_marl_attack.team/1"


@dataclass
class Team(TeamProtocol):
    """A team of this project's checkpoints: the shared agent network (pymarl's GRU ``RNNAgent``), its
    mixer, and the checkpoint metadata; one implementation of the team protocol
    (:class:`~torchrl_marl_attack.teams.TeamProtocol`)."""

    qnet: AgentQNetwork
    mixer: torch.nn.Module
    metadata: dict = field(default_factory=dict)
    label: str = "team"

    @property
    def map_name(self) -> str:
        return self.metadata["map"]

    @property
    def n_agents(self) -> int:
        return self.qnet.n_agents

    @property
    def n_actions(self) -> int:
        return self.qnet.n_actions

    @property
    def recurrent(self) -> bool:
        return self.qnet.recurrent

    def policy(self):
        """:func:`~torchrl_marl_attack.modules.make_team_policy`: the Q-network, then the masked greedy action."""
        return make_team_policy(self.qnet)

    def env_transforms(self) -> list:
        return list(team_env_transforms(self.qnet))

    def wrap_env(self, env):
        """:func:`~torchrl_marl_attack.modules.team_env`: ``InitTracker`` and the GRU state's primer."""
        return team_env(env, self.qnet)

    def q_function(self, tensordict, agent: int):
        """:meth:`~torchrl_marl_attack.modules.AgentQNetwork.agent_q_function` (its analytic Jacobian)."""
        return self.qnet.agent_q_function(tensordict, agent)

    def check_env(self, env) -> None:
        check_compatible(self.metadata, env, self.label)

    def modules(self) -> list:
        return [self.qnet, self.mixer]

    def fingerprint(self) -> str:
        return state_fingerprint(self.qnet, self.mixer)


def save_team(path, qnet: AgentQNetwork, mixer, *, map_name: str, mixer_kind: str, state_dim: int,
              mixer_embed_dim: int = 32, config: dict | None = None, extra: dict | None = None,
              enemy_ai: str = "sticky", hypernet_layers: int = 1, hypernet_embed: int = 64) -> None:
    """Writes the team's weights and metadata to ``path`` (safetensors), atomically.

    ``enemy_ai`` names the scripted AI the team was trained against (see
    :class:`~torchrl_marl_attack.envs.BattleConfig`); loading warns on another one.
    ``hypernet_layers`` / ``hypernet_embed``: QMIX's hypernetworks (:func:`~torchrl_marl_attack.modules.make_mixer`;
    written only where they are not this project's one layer).
    """
    tensors = {f"qnet.{k}": v.detach().cpu().contiguous() for k, v in qnet.state_dict().items()}
    tensors.update({f"mixer.{k}": v.detach().cpu().contiguous() for k, v in mixer.state_dict().items()})
    meta = {
        "format": FORMAT,
        "map": map_name,
        "enemy_ai": enemy_ai,
        "qnet": qnet.config(),
        "mixer": {"kind": mixer_kind, "state_dim": state_dim, "embed_dim": mixer_embed_dim,
                  **({"hypernet_layers": hypernet_layers, "hypernet_embed": hypernet_embed}
                     if hypernet_layers != 1 else {})},
        "config": config or {},
        "versions": _versions(),
        **(extra or {}),
    }
    atomic_write(path, lambda tmp: save_file(tensors, tmp, metadata={"team": json.dumps(meta)}))


def read_metadata(path) -> dict:
    """The metadata of a team checkpoint, without loading its weights."""
    return read_safetensors_metadata(path, "team", FORMAT)


def check_compatible(meta: dict, env, path="checkpoint") -> None:
    """Raises :class:`CheckpointMismatchError` if ``meta`` does not fit ``env``."""
    problems = []
    if meta["map"] != env.map.name:
        problems.append(f"it was trained on map {meta['map']!r}, the env is {env.map.name!r}")
    q = meta["qnet"]
    if q["obs_dim"] != env.layout.size:
        problems.append(f"observation size {q['obs_dim']} != env's {env.layout.size}")
    if q["n_actions"] != env.n_actions:
        problems.append(f"{q['n_actions']} actions != env's {env.n_actions}")
    if q["n_agents"] != env.n_agents:
        problems.append(f"{q['n_agents']} agents != env's {env.n_agents}")
    state_dim = env.observation_spec["state"].shape[-1]
    if meta["mixer"]["state_dim"] != state_dim:
        problems.append(f"state size {meta['mixer']['state_dim']} != env's {state_dim}")
    if problems:
        raise CheckpointMismatchError(f"{path} does not fit this env: " + "; ".join(problems)
                                      + f". Use a checkpoint trained on {env.map.name!r} or make_env({meta['map']!r}).")
    warn_if_other_enemy_ai(meta, env, path, stacklevel=4)


def env_for_team(meta: dict, num_envs: int = 1, device="cpu", seed: int | None = None, stream: str | None = None,
                 absent_agents=(), enemy_ai: str | None = None):
    """The env a team checkpoint was trained on, from its metadata alone.

    A team of the battle (no ``"task"`` in its metadata) plays its map against ``enemy_ai``
    (default: the scripted AI it was trained against), ``absent_agents`` removed; a team of
    another task (``vmas:...``, ``pettingzoo:...``) plays that task with the arguments it was
    trained with (:func:`~torchrl_marl_attack.envs.make_task_env`), where the battle's
    options do not apply and are refused.
    """
    from torchrl_marl_attack.envs.tasks import make_task_env

    task = meta.get("task")
    if task is None:
        return make_task_env(meta["map"], num_envs=num_envs, device=device, seed=seed, stream=stream,
                             absent_agents=tuple(absent_agents), enemy_ai=enemy_ai or trained_enemy_ai(meta))
    given = {k: v for k, v in (("absent_agents", tuple(absent_agents)), ("enemy_ai", enemy_ai)) if v}
    if given:
        raise ValueError(f"{sorted(given)} apply to the combat battle only; this team was trained on {task['name']!r}")
    return make_task_env(task["name"], num_envs=num_envs, device=device, seed=seed, stream=stream,
                         max_steps=task.get("max_steps"), **(task.get("kwargs") or {}))


def trained_enemy_ai(meta: dict) -> str:
    """The scripted AI a checkpoint was trained against (``"sticky"`` when it does not say: before 0.2)."""
    return meta.get("enemy_ai", "sticky")


def warn_if_other_enemy_ai(meta: dict, env, path="checkpoint", stacklevel: int = 3) -> None:
    """Warns when a checkpoint was trained against another scripted AI than ``env``'s.

    Not an error: playing a team against an AI it has not seen is a fair experiment
    (it measures transfer), but it is rarely what one means. Checkpoints written
    before version 0.2 carry no ``enemy_ai`` and were all trained against ``"sticky"``.
    """
    trained = trained_enemy_ai(meta)
    battle = getattr(env, "battle", None)
    current = getattr(getattr(battle, "config", None), "enemy_ai", None)
    if current is not None and trained != current:
        warnings.warn(f"{path} was trained against the {trained!r} scripted AI, the env runs {current!r}: "
                      f"results measure transfer to another opponent. make_env(..., enemy_ai={trained!r}) "
                      "plays the one it was trained against.", stacklevel=stacklevel)


def _validated_team_meta(meta: dict, path) -> dict:
    """Types and ranges of a team's metadata, then its tensor shapes, before anything is allocated."""
    if not isinstance(meta.get("map"), str):
        raise CheckpointMismatchError(f"{path}: metadata map={meta.get('map')!r} must be a map name")
    q, m = meta.get("qnet"), meta.get("mixer")
    if not isinstance(q, dict) or not isinstance(m, dict):
        raise CheckpointMismatchError(f"{path}: metadata needs 'qnet' and 'mixer' objects")
    for key in ("obs_dim", "n_actions", "n_agents", "hidden_size"):
        _field(q, key, path, int, "qnet.")
    _field(q, "recurrent", path, bool, "qnet.")
    if m.get("kind") not in ("qmix", "vdn"):
        raise CheckpointMismatchError(f"{path}: metadata mixer.kind={m.get('kind')!r} must be 'qmix' or 'vdn'")
    _field(m, "state_dim", path, int, "mixer.")
    _field(m, "embed_dim", path, int, "mixer.")
    if m.get("hypernet_layers", 1) not in (1, 2):
        raise CheckpointMismatchError(f"{path}: metadata mixer.hypernet_layers={m.get('hypernet_layers')!r} must be "
                                      f"1 or 2")
    if "hypernet_embed" in m:
        _field(m, "hypernet_embed", path, int, "mixer.")
    blank = q.get("init_blank")
    if blank is not None and not (isinstance(blank, list) and len(blank) == 2
                                  and all(isinstance(v, int) and not isinstance(v, bool) for v in blank)):
        raise CheckpointMismatchError(f"{path}: metadata qnet.init_blank={blank!r} must be [start, stop]")
    unknown = sorted(set(q) - {"obs_dim", "n_actions", "n_agents", "hidden_size", "recurrent", "init_blank"})
    if unknown:
        raise CheckpointMismatchError(f"{path}: metadata qnet has unknown field(s) {unknown}")
    with torch.device("meta"):  # shapes only: nothing is allocated
        try:
            qnet = AgentQNetwork(**q)
        except ValueError as err:
            raise CheckpointMismatchError(f"{path}: metadata qnet: {err}") from None
        mixer = make_mixer(**_mixer_args(meta), device="meta")
    _check_tensor_shapes(path, qnet, "qnet.")
    _check_tensor_shapes(path, mixer, "mixer.")
    return meta


def _mixer_args(meta: dict) -> dict:
    """:func:`~torchrl_marl_attack.modules.make_mixer`'s arguments from a team's metadata."""
    m = meta["mixer"]
    return dict(kind=m["kind"], n_agents=meta["qnet"]["n_agents"], state_dim=m["state_dim"], embed_dim=m["embed_dim"],
                hypernet_layers=m.get("hypernet_layers", 1), hypernet_embed=m.get("hypernet_embed", 64))


def load_team(path, env=None, device="cpu") -> Team:
    """Loads a team checkpoint (never executing code from the file).

    Args:
        path: a ``.safetensors`` file written by :func:`save_team`.
        env: if given, the checkpoint must fit it (map, sizes), else
            :class:`CheckpointMismatchError`.
        device: where to put the networks.
    """
    path = str(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no checkpoint at {path}")
    meta = _validated_team_meta(read_metadata(path), path)
    if env is not None:
        check_compatible(meta, env, path)
    tensors = load_file(path, device=str(device))
    qnet = AgentQNetwork(**meta["qnet"]).to(device)
    qnet.load_state_dict({k[5:]: v for k, v in tensors.items() if k.startswith("qnet.")})
    mixer = make_mixer(**_mixer_args(meta), device=device)
    mixer.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("mixer.")})
    qnet.eval()
    mixer.eval()
    return Team(qnet=qnet, mixer=mixer, metadata=meta)


def load_pretrained(name: str = "qmix_2s3z", env=None, device="cpu") -> Team:
    """Loads a team shipped with the package, e.g. ``load_pretrained("qmix_2s3z")``."""
    return load_team(pretrained_path(name), env=env, device=device)
