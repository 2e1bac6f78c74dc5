"""Seed streams: training, in-run evaluation, checkpoint selection and reporting never share a battle.

A battle's start positions come from its env's generator, so two envs seeded alike
play the same battles. Before version 0.3 every recipe seeded its env with the user's
``seed`` directly: an adversary trained with ``seed=0`` started its first resets on
exactly the battles that ``recipes/evaluate.py seed=0`` reported. Now each purpose has
its own *stream*: the generator seed is a hash of the purpose and the user's seed, so
``seed=0`` of the ``"train"`` stream and ``seed=0`` of the ``"report"`` stream are
unrelated generators (``tests/test_seeding.py`` checks that their starts never
coincide over thousands of battles).

=============  ==============================================================
stream         used by
=============  ==============================================================
``train``      the collectors of ``train_team.py`` / ``train_adversary.py``
``eval``       their in-run greedy evaluations (which pick ``best.safetensors``)
``select``     :func:`~torchrl_marl_attack.selection.select_checkpoint`
``report``     ``evaluate.py``, ``paper.py``, ``table1.py``, ``demo.py``: every figure shown
=============  ==============================================================

Example:
    >>> from torchrl_marl_attack.seeding import stream_seed
    >>> stream_seed("report", 0) != stream_seed("train", 0)
    True
    >>> stream_seed("report", 0) == stream_seed("report", 0)   # deterministic, across processes too
    True
    >>> stream_seed("test", 0)
    Traceback (most recent call last):
    ...
    ValueError: unknown seed stream 'test'; valid streams: ['eval', 'report', 'select', 'train']
"""

from __future__ import annotations

import hashlib

__all__ = ["STREAMS", "stream_seed", "check_stream", "check_seed", "seed_record"]

#: The purposes a battle can be drawn for; each is a separate stream of battles.
STREAMS = ("train", "eval", "select", "report")


def check_stream(stream) -> str:
    """``stream`` if it names a stream of :data:`STREAMS`, else a ``ValueError`` listing them."""
    if not isinstance(stream, str) or stream not in STREAMS:
        raise ValueError(f"unknown seed stream {stream!r}; valid streams: {sorted(STREAMS)}")
    return stream


def check_seed(seed) -> int:
    """``seed`` as an ``int`` (an integral float such as ``3.0`` is accepted), else a ``ValueError``."""
    if isinstance(seed, bool) or not isinstance(seed, int):
        try:
            if isinstance(seed, bool) or int(seed) != seed:
                raise ValueError
            seed = int(seed)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"seed must be an integer, got {seed!r}") from None
    return seed


def stream_seed(stream: str, seed: int) -> int:
    """The generator seed of the user's ``seed`` in ``stream`` (a 63-bit integer).

    A cryptographic hash (BLAKE2b) of ``"torchrl_marl_attack/<stream>/<seed>"``: the same in
    every process and on every machine, and unrelated between streams.
    """
    check_stream(stream)
    seed = check_seed(seed)
    digest = hashlib.blake2b(f"torchrl_marl_attack/{stream}/{seed}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") & (2**63 - 1)


def seed_record(stream: str, seed: int) -> dict:
    """What a result or a checkpoint records of the battles it used: ``{"stream", "seed", "battle_seed"}``."""
    battle_seed = stream_seed(stream, seed)  # checks both first
    return {"stream": stream, "seed": int(seed), "battle_seed": battle_seed}
