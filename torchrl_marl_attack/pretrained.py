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
import warnings
from dataclasses import dataclass, field
from importlib import resources

import torch
from safetensors.torch import load_file, safe_open, save_file

from torchrl_marl_attack.modules.qnet import AgentQNetwork, make_mixer, make_team_policy, team_env, team_env_transforms
from torchrl_marl_attack.teams.protocol import TeamProtocol, state_fingerprint
from torchrl_marl_attack.utils import atomic_write

__all__ = ["Team", "save_team", "load_team", "env_for_team", "load_pretrained", "PRETRAINED", "CheckpointMismatchError", "Adversary", "JointAdversaryNetwork",
           "make_adversary_network", "save_adversary", "load_adversary", "load_pretrained_adversary", "resolve_team_path", "trained_enemy_ai",
           "resolve_adversary_path", "pretrained_adversary_path", "shipped_adversary_name", "PRETRAINED_ADVERSARIES", "read_metadata",
           "read_adversary_metadata", "read_checkpoint_metadata", "read_safetensors_metadata", "PRETRAINED_DETECTORS", "resolve_detector_path",
           "read_manifest", "manifest_markdown"]

FORMAT = "torchrl_marl_attack.team/1"


def read_manifest() -> list[dict]:
    """The shipped checkpoints (``checkpoints/manifest.json``): each one's ``name`` (what it is: map, victim(s),
    what it was trained against), older ``aliases``, ``file``, ``kind`` (team | adversary | detector) and a
    ``description``; the loaders and the docs read it.

        >>> next(e for e in read_manifest() if e["name"] == "owr_2s3z_victim3")["aliases"]
        ['owr_2s3z_v3']
    """
    with (resources.files("torchrl_marl_attack") / "checkpoints" / "manifest.json").open() as f:
        data = json.load(f)
    if data.get("format") != "torchrl_marl_attack.manifest/1":
        raise ValueError(f"checkpoints/manifest.json: unsupported format {data.get('format')!r}")
    return data["checkpoints"]


def manifest_markdown() -> str:
    """The docs page of the shipped checkpoints, from the manifest (``docs/reference/checkpoints.md``; a test keeps
    the two equal)."""
    lines = ["# Shipped checkpoints", "",
             "Generated from `torchrl_marl_attack/checkpoints/manifest.json` by "
             "`python -c \"from torchrl_marl_attack.pretrained import manifest_markdown; print(manifest_markdown())\"`. "
             "Load one as `pretrained:NAME` (an older alias works too).", "",
             "| name | kind | map | victim(s) | trained against | what it is | older alias |", "|---|---|---|---|---|---|---|"]
    for e in read_manifest():
        victims = ", ".join(map(str, e.get("victims") or [])) or "-"
        against = e.get("against") or "-"
        if e.get("defence"):
            against += " behind detector_2s3z + quarantine"
        lines.append(f"| `{e['name']}` | {e['kind']} | {e['map']} | {victims} | {against} | {e['description']} | "
                     f"{', '.join(f'`{a}`' for a in e['aliases']) or '-'} |")
    return "\n".join(lines) + "\n"


def _shipped_names(kind: str) -> dict:
    """name or alias -> file of the shipped checkpoints of ``kind``."""
    return {n: e["file"] for e in read_manifest() if e["kind"] == kind for n in [e["name"], *e["aliases"]]}


#: Shipped teams by name (and older alias): ``qmix_2s3z`` (the paper's victim team), ``qmix_2s3z_surrogate`` (a
#: replica for transfer attacks), ``qmix_2s3z_atla`` (adversarially trained; alias ``qmix_2s3z_robust``).
PRETRAINED = _shipped_names("team")


class CheckpointMismatchError(ValueError):
    """The checkpoint was trained for another env (map, sizes) than the one given."""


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


def _versions() -> dict:
    import tensordict
    import torchrl
    import vmas

    import torchrl_marl_attack

    return {"torch": torch.__version__, "torchrl": torchrl.__version__, "tensordict": tensordict.__version__,
            "vmas": getattr(vmas, "__version__", "unknown"), "torchrl_marl_attack": torchrl_marl_attack.__version__}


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


def read_safetensors_metadata(path, field: str, fmt: str) -> dict:
    """The JSON metadata ``field`` of a safetensors checkpoint (``team``, ``adversary``, ``detector``), checked
    to be of format ``fmt``, without loading its weights."""
    with safe_open(str(path), framework="pt") as f:
        raw = (f.metadata() or {}).get(field)
    if raw is None:
        raise ValueError(f"{path} is not a torchrl_marl_attack {field} checkpoint (no {field!r} metadata)")
    meta = json.loads(raw)
    if meta.get("format") != fmt:
        raise ValueError(f"{path}: unsupported {field} format {meta.get('format')!r}, expected {fmt!r}")
    return meta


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


# ---------------------------------------------------------------- metadata checks
#: The largest layer a checkpoint may declare. Metadata is read before any weight: a
#: tampered size must be refused before it is allocated, not by the strict load after.
MAX_LAYER_SIZE = 65_536


def _field(meta: dict, key: str, path, kind, where: str = "", low: int = 1, high: int = MAX_LAYER_SIZE):
    """``meta[key]`` checked for type (``int``: not bool; ``bool``: a real JSON boolean) and range."""
    name = f"{where}{key}"
    if key not in meta:
        raise CheckpointMismatchError(f"{path}: metadata lacks {name!r}; not a checkpoint this library wrote")
    value = meta[key]
    if kind is bool:
        if not isinstance(value, bool):
            raise CheckpointMismatchError(f"{path}: metadata {name}={value!r} must be true or false")
        return value
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise CheckpointMismatchError(f"{path}: metadata {name}={value!r} must be an integer in [{low}, {high}]")
    return value


def _check_tensor_shapes(path, module: torch.nn.Module, prefix: str = "") -> None:
    """The file's tensors (read from the header, not loaded) match ``module``'s, a model on the meta device."""
    expected = {prefix + k: tuple(v.shape) for k, v in module.state_dict().items()}
    with safe_open(str(path), framework="pt") as f:
        stored = {k: tuple(f.get_slice(k).get_shape()) for k in f.keys() if k.startswith(prefix)}
    if stored != expected:
        missing = sorted(set(expected) - set(stored))
        extra = sorted(set(stored) - set(expected))
        wrong = sorted(k for k in set(expected) & set(stored) if expected[k] != stored[k])
        detail = "; ".join(x for x in (f"missing {missing}" if missing else "", f"unexpected {extra}" if extra else "",
                                       ", ".join(f"{k} is {list(stored[k])}, metadata implies {list(expected[k])}"
                                                 for k in wrong[:3])) if x)
        raise CheckpointMismatchError(f"{path}: the weights do not match the network its metadata describes: {detail}")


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


def pretrained_path(name: str) -> str:
    """File path of a checkpoint shipped inside the package."""
    return _shipped(name, PRETRAINED, "team")


def _shipped(name: str, registry: dict, what: str) -> str:
    """The file of shipped checkpoint ``name`` of ``registry`` (teams or adversaries)."""
    if name not in registry:
        raise KeyError(f"unknown pretrained {what} {name!r}; shipped: {sorted(registry)}")
    path = resources.files("torchrl_marl_attack") / "checkpoints" / registry[name]
    if not path.is_file():
        raise FileNotFoundError(f"pretrained {what} {name!r} is not shipped in this installation ({path})")
    return str(path)


def _resolve(spec: str, shipped, what: str, names) -> str:
    """``"pretrained:NAME"`` -> ``shipped(NAME)``; anything else must be an existing path."""
    spec = str(spec)
    if spec.startswith("pretrained:"):
        return shipped(spec.split(":", 1)[1])
    if not os.path.exists(spec):
        raise FileNotFoundError(f"{what} checkpoint {spec!r} not found; pass a .safetensors path or "
                                f"pretrained:NAME with NAME in {sorted(names)}")
    return spec


def resolve_team_path(spec: str) -> str:
    """``"pretrained:NAME"`` -> the shipped file; anything else must be an existing path."""
    return _resolve(spec, pretrained_path, "team", PRETRAINED)


def load_pretrained(name: str = "qmix_2s3z", env=None, device="cpu") -> Team:
    """Loads a team shipped with the package, e.g. ``load_pretrained("qmix_2s3z")``."""
    return load_team(pretrained_path(name), env=env, device=device)


# ---------------------------------------------------------------- adversaries
ADVERSARY_FORMAT = "torchrl_marl_attack.adversary/1"
#: Shipped adversaries by name (and older alias), from the manifest (:func:`read_manifest`): ``<family>_<map>_victim<k>``
#: for OW / OWR (``ow``, ``owr``: reading the victim's observation and the global state; ``ow_obs``, ``owr_obs``: the
#: observation only, as the paper's) trained against the shipped team, with ``_vs_quarantine`` (against the team behind
#: its detector and quarantine), ``_vs_atla`` (against the ATLA team), ``_budget25`` (under a 25% step budget) and
#: ``owr_2s3z_victims01_joint`` (one network, a head per Stalker).
PRETRAINED_ADVERSARIES = _shipped_names("adversary")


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


def shipped_adversary_name(prefix: str, map_name: str, victim: int = 0) -> str | None:
    """The shipped ``prefix`` adversary (``ow``, ``owr``, ``ow_obs``, ``owr_obs``) of ``victim`` on ``map_name``,
    trained against the shipped team at every step with no defence; None if not shipped.

    >>> shipped_adversary_name("owr", "2s3z"), shipped_adversary_name("owr", "2s3z", victim=2)
    ('owr_2s3z_victim0', 'owr_2s3z_victim2')
    >>> shipped_adversary_name("ow", "2s3z", victim=4) is None
    True
    """
    for e in read_manifest():  # the plain one: trained against the shipped team, undefended, every step, one victim
        if (e["kind"] == "adversary" and e.get("family") == prefix and e["map"] == map_name
                and e["victims"] == [int(victim)] and e.get("against") == f"qmix_{map_name}" and not e.get("defence")
                and "_budget" not in e["name"]):
            return e["name"]
    return None


def pretrained_adversary_path(name: str) -> str:
    """The file of a shipped adversary (see :data:`PRETRAINED_ADVERSARIES`)."""
    return _shipped(name, PRETRAINED_ADVERSARIES, "adversary")


def resolve_adversary_path(spec: str) -> str:
    """``"pretrained:NAME"`` -> the shipped adversary's file; anything else must be an existing path."""
    return _resolve(spec, pretrained_adversary_path, "adversary", PRETRAINED_ADVERSARIES)


#: Shipped detectors (:mod:`torchrl_marl_attack.defences.detector`): ``detector_2s3z`` watches ``qmix_2s3z``.
PRETRAINED_DETECTORS = _shipped_names("detector")


def resolve_detector_path(spec: str) -> str:
    """``"pretrained:NAME"`` -> the shipped detector's file; anything else must be an existing path."""
    return _resolve(spec, lambda name: _shipped(name, PRETRAINED_DETECTORS, "detector"), "detector",
                    PRETRAINED_DETECTORS)


def load_pretrained_adversary(name: str = "owr_2s3z", env=None, device="cpu") -> Adversary:
    """Loads an adversary shipped with the package, e.g. ``load_pretrained_adversary("owr_2s3z")``."""
    return load_adversary(pretrained_adversary_path(name), env=env, device=device)
