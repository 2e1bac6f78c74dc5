"""EpisodeAssembler: whole padded episodes out of a collector's stream, exactly as one step at a time."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from torchrl_marl_attack.data import EpisodeAssembler

MASK = ("collector", "mask")
KEYS = [("agents", "observation"), ("agents", "action"), "state", ("next", "reward"), ("next", "done"),
        ("next", "battle_won")]


def _reference(batches, num_envs, max_length):
    """Step by step: every frame written at its env's cursor; an episode handed back (in frame, then env
    order) when its step is done, and its env's row zeroed."""
    buffer, cursor, out = None, torch.zeros(num_envs, dtype=torch.long), []
    for batch in batches:
        batch = batch.select(*KEYS)
        if buffer is None:
            buffer = batch[:, :1].expand(num_envs, max_length).clone().zero_()
            buffer.set(MASK, torch.zeros(num_envs, max_length, dtype=torch.bool))
        finished = []
        for t in range(batch.batch_size[1]):
            step = batch[:, t].clone(False)
            step.set(MASK, torch.ones(num_envs, dtype=torch.bool))
            buffer[torch.arange(num_envs), cursor] = step
            cursor += 1
            done = step.get(("next", "done")).reshape(num_envs)
            for e in done.nonzero().squeeze(1).tolist():
                finished.append(buffer[e].clone())
                buffer[e] = buffer[e].zero_()
                cursor[e] = 0
        out.append(torch.stack(finished) if finished else None)
    return out


def _batches(seed, num_envs, frames, count, p_done):
    g = torch.Generator().manual_seed(seed)
    for _ in range(count):
        shape = (num_envs, frames)
        yield TensorDict({
            "agents": {"observation": torch.randn(*shape, 3, 4, generator=g),
                       "action": torch.randint(5, (*shape, 3), generator=g)},
            "state": torch.randn(*shape, 6, generator=g),
            "next": {"reward": torch.rand(*shape, 1, generator=g),
                     "done": torch.rand(*shape, 1, generator=g) < p_done,
                     "battle_won": torch.rand(*shape, 1, generator=g) < 0.5},
            "ignored": torch.zeros(*shape),
        }, list(shape))


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), num_envs=st.integers(1, 5), frames=st.integers(1, 9),
       p_done=st.sampled_from([0.0, 0.1, 0.4, 1.0]))
def test_episodes_equal_the_step_by_step_assembly(seed, num_envs, frames, p_done):
    max_length = 60  # longer than any episode of 6 batches of at most 9 frames: never refused here
    batches = list(_batches(seed, num_envs, frames, 6, p_done))
    assembler = EpisodeAssembler(num_envs, max_length, keys=KEYS)
    for got, want in zip((assembler.add(b) for b in batches), _reference(batches, num_envs, max_length)):
        assert (got is None) == (want is None)
        if want is not None:
            assert set(got.keys(True, True)) == set(want.keys(True, True))
            for key in want.keys(True, True):
                assert got.get(key).dtype == want.get(key).dtype
                assert torch.equal(got.get(key), want.get(key)), key
            lengths = got.get(MASK).sum(1)
            assert torch.equal(got.get(MASK), torch.arange(max_length) < lengths[:, None])  # a prefix
            assert bool(got.get(("next", "done"))[torch.arange(len(lengths)), lengths - 1].all())


def test_batches_longer_than_the_episode_limit():
    """More frames per batch than an episode may last (a short task, a long rollout): several episodes of an
    env end in one batch, as step by step."""
    batches = list(_batches(3, 2, 8, 3, 0.0))
    for k, b in enumerate(batches):  # env 0: episodes of 3 steps across batches; env 1: of 1 step
        frames = torch.arange(8) + 8 * k
        b.set(("next", "done"), torch.stack([(frames + 1) % 3 == 0, torch.ones(8, dtype=torch.bool)])[..., None])
    assembler = EpisodeAssembler(2, 3, keys=KEYS)
    for got, want in zip((assembler.add(b) for b in batches), _reference(batches, 2, 3)):
        assert got.batch_size == want.batch_size and got.batch_size[0] >= 10
        assert all(torch.equal(got.get(k), want.get(k)) for k in want.keys(True, True))


def test_an_episode_longer_than_max_length_is_refused_before_anything_changes():
    assembler = EpisodeAssembler(2, 5, keys=KEYS)
    first, second = _batches(0, 2, 4, 2, 0.0)
    assert assembler.add(first) is None
    before = assembler._buffer.clone()
    with pytest.raises(RuntimeError, match="max_length=5"):
        assembler.add(second)  # 8 steps without an end
    assert (assembler._buffer == before).all()


def test_a_batch_of_the_wrong_shape_is_refused():
    with pytest.raises(ValueError, match=r"expected a batch of shape \[3, frames\]"):
        EpisodeAssembler(3, 10, keys=KEYS).add(next(_batches(0, 2, 4, 1, 0.1)))
