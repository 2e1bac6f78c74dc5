"""Whole episodes out of a collector's stream, for recurrent training.

TorchRL's collectors yield ``[num_envs, frames]`` batches in which episodes start and
end anywhere and run across batches. Recurrent QMIX trains on whole episodes from
their first step (the agents' GRU starts from zero, as when acting), so
:class:`EpisodeAssembler` keeps one growing episode per env and hands back every
episode that has ended, padded to the episode limit, with a validity mask under
``("collector", "mask")``. The result goes straight into a TorchRL
``TensorDictReplayBuffer`` over ``LazyTensorStorage`` (pymarl's episode buffer).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

__all__ = ["EpisodeAssembler", "EPISODE_KEYS"]

MASK_KEY = ("collector", "mask")

#: What recurrent QMIX (and the adversary's DQN) need from each step.
EPISODE_KEYS = [
    ("agents", "observation"),
    ("agents", "action_mask"),
    ("agents", "action"),
    "state",
    ("next", "agents", "observation"),
    ("next", "agents", "action_mask"),
    ("next", "state"),
    ("next", "reward"),
    ("next", "terminated"),
    ("next", "truncated"),
    ("next", "done"),
    ("next", "battle_won"),
]


class EpisodeAssembler:
    """Cuts a stream of ``[num_envs, frames]`` batches into padded episodes.

    Args:
        num_envs: the collector's number of parallel envs.
        max_length: the longest possible episode (the map's episode limit).
        keys: the entries to keep (default :data:`EPISODE_KEYS`).

    Example:
        >>> from torchrl.collectors import Collector
        >>> from torchrl_marl_attack import make_env
        >>> from torchrl_marl_attack.modules import RandomLegalPolicy
        >>> env = make_env("3m", num_envs=4, seed=0)
        >>> collector = Collector(env, RandomLegalPolicy(seed=0), frames_per_batch=4 * 30, total_frames=4 * 60)
        >>> assembler = EpisodeAssembler(num_envs=4, max_length=env.map.episode_limit)
        >>> episodes = [assembler.add(batch) for batch in collector]
        >>> collector.shutdown()
    """

    def __init__(self, num_envs: int, max_length: int, keys=None):
        self.num_envs, self.max_length = int(num_envs), int(max_length)
        self.keys = list(EPISODE_KEYS if keys is None else keys)
        self._buffer: TensorDictBase | None = None
        self._cursor = None

    def add(self, batch: TensorDictBase) -> TensorDictBase | None:
        """Adds a collector batch ``[num_envs, frames]``; returns the finished episodes or None.

        The returned TensorDict is ``[n_finished, max_length]``; steps past an
        episode's end are zeros with ``("collector", "mask")`` False.
        """
        if batch.batch_size[0] != self.num_envs or batch.ndim != 2:
            raise ValueError(f"expected a batch of shape [{self.num_envs}, frames], got {tuple(batch.batch_size)}")
        batch = batch.select(*self.keys, strict=False)  # a task without a win or a truncation has fewer
        if self._buffer is None:
            self._buffer = batch[:, :1].expand(self.num_envs, self.max_length).clone().zero_()
            self._buffer.set(MASK_KEY, torch.zeros(self.num_envs, self.max_length, dtype=torch.bool, device=batch.device))
            self._cursor = torch.zeros(self.num_envs, dtype=torch.long, device=batch.device)
        rows = torch.arange(self.num_envs, device=batch.device)
        finished = []
        for t in range(batch.batch_size[1]):
            step = batch[:, t]
            if (self._cursor >= self.max_length).any():
                raise RuntimeError(f"an episode ran longer than max_length={self.max_length}; "
                                   "pass the map's episode limit")
            step = step.clone(False)
            step.set(MASK_KEY, torch.ones(self.num_envs, dtype=torch.bool, device=batch.device))
            self._buffer[rows, self._cursor] = step
            self._cursor += 1
            done = step.get(("next", "done")).reshape(self.num_envs)
            if done.any():
                index = done.nonzero().squeeze(1)
                finished.append(self._buffer[index].clone())
                self._buffer[index] = self._buffer[index].zero_()
                self._cursor[index] = 0
        if not finished:
            return None
        return torch.cat(finished) if len(finished) > 1 else finished[0]
