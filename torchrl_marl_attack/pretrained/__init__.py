"""Team checkpoints: small safetensors files with metadata, checked against the env.

A team checkpoint holds the agent Q-network and the mixer weights in the
`safetensors` format (tensors and a string map, no pickle: loading a file from a
stranger cannot run code) and, in its metadata, the map, observation size, action
count, network shape, training config and library versions. :func:`load_team`
refuses a checkpoint whose metadata does not fit the env, with a message that says
what differs. Files are written atomically (temporary file, then ``os.replace``).

    >>> from torchrl_marl_attack.pretrained import load_pretrained
    >>> team = load_pretrained("qmix_2s3z")   # doctest: +SKIP

Layout: :mod:`.manifest` (the shipped files, ``pretrained:NAME``), :mod:`.checkpoint` (the metadata every kind
shares), :mod:`.teams`, :mod:`.adversaries`; the detectors' files are :mod:`torchrl_marl_attack.defences.detector`'s.
Everything is importable from here.
"""

from __future__ import annotations

from torchrl_marl_attack.pretrained.manifest import (  # noqa: F401 (the package's names, as before the split)
    PRETRAINED, PRETRAINED_ADVERSARIES, PRETRAINED_DETECTORS, _resolve, _shipped, _shipped_names,
    manifest_markdown, pretrained_adversary_path, pretrained_path, read_manifest, resolve_adversary_path,
    resolve_detector_path, resolve_team_path, shipped_adversary_name)
from torchrl_marl_attack.pretrained.checkpoint import (  # noqa: F401 (the package's names, as before the split)
    CheckpointMismatchError, MAX_LAYER_SIZE, _check_tensor_shapes, _field, _versions,
    read_safetensors_metadata)
from torchrl_marl_attack.pretrained.teams import (  # noqa: F401 (the package's names, as before the split)
    FORMAT, Team, _mixer_args, _validated_team_meta, check_compatible, env_for_team, load_pretrained,
    load_team, read_metadata, save_team, trained_enemy_ai, warn_if_other_enemy_ai)
from torchrl_marl_attack.pretrained.adversaries import (  # noqa: F401 (the package's names, as before the split)
    ADVERSARY_FORMAT, Adversary, BUDGET_FEATURES, JointAdversaryNetwork, _validated_adversary_meta,
    adversary_budget, load_adversary, load_pretrained_adversary, make_adversary_network,
    read_adversary_metadata, read_checkpoint_metadata, save_adversary)

__all__ = [
    "Team", "save_team", "load_team", "env_for_team", "load_pretrained", "PRETRAINED",
    "CheckpointMismatchError", "Adversary", "JointAdversaryNetwork", "make_adversary_network",
    "save_adversary", "load_adversary", "load_pretrained_adversary", "resolve_team_path", "trained_enemy_ai",
    "resolve_adversary_path", "pretrained_adversary_path", "shipped_adversary_name", "PRETRAINED_ADVERSARIES",
    "read_metadata", "read_adversary_metadata", "read_checkpoint_metadata", "read_safetensors_metadata",
    "PRETRAINED_DETECTORS", "resolve_detector_path", "read_manifest", "manifest_markdown", "pretrained_path",
    "MAX_LAYER_SIZE", "FORMAT", "check_compatible", "warn_if_other_enemy_ai", "ADVERSARY_FORMAT",
    "BUDGET_FEATURES", "adversary_budget",
]
