"""What every checkpoint kind shares: its metadata in the safetensors header, read before any weight, with the
sizes it may declare bounded, and the error a file that does not fit its env raises."""

from __future__ import annotations

import json

import torch
from safetensors.torch import safe_open



class CheckpointMismatchError(ValueError):
    """The checkpoint was trained for another env (map, sizes) than the one given."""


def _versions() -> dict:
    import tensordict
    import torchrl
    import vmas

    import torchrl_marl_attack

    return {"torch": torch.__version__, "torchrl": torchrl.__version__, "tensordict": tensordict.__version__,
            "vmas": getattr(vmas, "__version__", "unknown"), "torchrl_marl_attack": torchrl_marl_attack.__version__}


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
