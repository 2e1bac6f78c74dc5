"""Team checkpoints: small safetensors files with metadata, checked against the env.

A team checkpoint holds the agent Q-network and the mixer weights in the
`safetensors` format (tensors and a string map, no pickle: loading a file from a
stranger cannot run code) and, in its metadata, the map, observation size, action
count, network shape, training config and library versions. :func:`load_team`
refuses a checkpoint whose metadata does not fit the env, with a message that says
what differs. Files are written atomically (temporary file, then ``os.replace``).

    >>> from torchrl_marl_attack.pretrained import load_pretrained
    >>> team = load_pretrained("qmix_2s3z")   # doctest: +SKIP
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from importlib import resources

import torch
from safetensors.torch import load_file, safe_open, save_file

from torchrl_marl_attack.modules.qnet import AgentQNetwork, make_mixer

__all__ = ["Team", "save_team", "load_team", "load_pretrained", "PRETRAINED", "CheckpointMismatchError"]

FORMAT = "torchrl_marl_attack.team/1"
PRETRAINED = {"qmix_2s3z": "qmix_2s3z.safetensors", "qmix_3m": "qmix_3m.safetensors"}


class CheckpointMismatchError(ValueError):
    """The checkpoint was trained for another env (map, sizes) than the one given."""


@dataclass
class Team:
    """A trained team: the shared agent network, its mixer, and the checkpoint metadata."""

    qnet: AgentQNetwork
    mixer: torch.nn.Module
    metadata: dict = field(default_factory=dict)

    @property
    def map_name(self) -> str:
        return self.metadata["map"]


def _versions() -> dict:
    import tensordict
    import torchrl
    import vmas

    import torchrl_marl_attack

    return {"torch": torch.__version__, "torchrl": torchrl.__version__, "tensordict": tensordict.__version__,
            "vmas": getattr(vmas, "__version__", "unknown"), "torchrl_marl_attack": torchrl_marl_attack.__version__}


def save_team(path, qnet: AgentQNetwork, mixer, *, map_name: str, mixer_kind: str, state_dim: int,
              mixer_embed_dim: int = 32, config: dict | None = None, extra: dict | None = None) -> None:
    """Writes the team's weights and metadata to ``path`` (safetensors), atomically."""
    tensors = {f"qnet.{k}": v.detach().cpu().contiguous() for k, v in qnet.state_dict().items()}
    tensors.update({f"mixer.{k}": v.detach().cpu().contiguous() for k, v in mixer.state_dict().items()})
    meta = {
        "format": FORMAT,
        "map": map_name,
        "qnet": qnet.config(),
        "mixer": {"kind": mixer_kind, "state_dim": state_dim, "embed_dim": mixer_embed_dim},
        "config": config or {},
        "versions": _versions(),
        **(extra or {}),
    }
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, suffix=".tmp")
    os.close(fd)
    try:
        save_file(tensors, tmp, metadata={"team": json.dumps(meta)})
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def read_metadata(path) -> dict:
    """The metadata of a team checkpoint, without loading its weights."""
    with safe_open(str(path), framework="pt") as f:
        raw = (f.metadata() or {}).get("team")
    if raw is None:
        raise ValueError(f"{path} is not a torchrl_marl_attack team checkpoint (no 'team' metadata)")
    meta = json.loads(raw)
    if meta.get("format") != FORMAT:
        raise ValueError(f"{path}: unsupported checkpoint format {meta.get('format')!r}, expected {FORMAT!r}")
    return meta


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
    meta = read_metadata(path)
    if env is not None:
        check_compatible(meta, env, path)
    tensors = load_file(path, device=str(device))
    qnet = AgentQNetwork(**meta["qnet"]).to(device)
    qnet.load_state_dict({k[5:]: v for k, v in tensors.items() if k.startswith("qnet.")})
    m = meta["mixer"]
    mixer = make_mixer(m["kind"], n_agents=meta["qnet"]["n_agents"], state_dim=m["state_dim"],
                       embed_dim=m["embed_dim"], device=device)
    mixer.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("mixer.")})
    qnet.eval()
    mixer.eval()
    return Team(qnet=qnet, mixer=mixer, metadata=meta)


def pretrained_path(name: str) -> str:
    """File path of a checkpoint shipped inside the package."""
    if name not in PRETRAINED:
        raise KeyError(f"unknown pretrained team {name!r}; shipped: {sorted(PRETRAINED)}")
    path = resources.files("torchrl_marl_attack") / "checkpoints" / PRETRAINED[name]
    if not path.is_file():
        raise FileNotFoundError(f"pretrained team {name!r} is not shipped in this installation ({path})")
    return str(path)


def load_pretrained(name: str = "qmix_2s3z", env=None, device="cpu") -> Team:
    """Loads a team shipped with the package, e.g. ``load_pretrained("qmix_2s3z")``."""
    return load_team(pretrained_path(name), env=env, device=device)
