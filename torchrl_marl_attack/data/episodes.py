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

from torchrl_marl_attack.keys import COLLECTOR_MASK_KEY as MASK_KEY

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
        E, F, L = self.num_envs, batch.batch_size[1], self.max_length
        device = batch.device
        if self._buffer is None:
            self._buffer = batch[:, :1].expand(E, L).clone().zero_()
            self._buffer.set(MASK_KEY, torch.zeros(E, L, dtype=torch.bool, device=device))
            self._cursor = torch.zeros(E, dtype=torch.long, device=device)
        # The whole batch at once (a loop over its frames cost 3.4 ms a frame): every step's place in its
        # episode, each env's growing episode followed by its frames on one timeline [E, L + F], and the
        # episodes that ended cut out of it in the order they ended (frame, then env), as one step at a time.
        done = batch.get(("next", "done")).reshape(E, F)
        frames = torch.arange(F, device=device)
        ended = torch.where(done, frames, -1)
        last_end = torch.cummax(ended, dim=1).values  # the last frame <= t that ended an episode, or -1
        before = torch.cat([torch.full((E, 1), -1, device=device, dtype=last_end.dtype), last_end[:, :-1]], dim=1)
        start = torch.where(before < 0, 0, self._cursor[:, None] + before + 1)  # episode start on the timeline
        place = self._cursor[:, None] + frames - start  # the step's index in its episode
        if bool((place >= L).any()):
            raise RuntimeError(f"an episode ran longer than max_length={L}; pass the map's episode limit")
        step = batch.clone(False)
        step.set(MASK_KEY, torch.ones(E, F, dtype=torch.bool, device=device))
        timeline = torch.cat([self._buffer, step.clone().zero_()], dim=1)  # F may exceed L
        rows = torch.arange(E, device=device)[:, None]
        timeline[rows, self._cursor[:, None] + frames] = step
        offsets = torch.arange(L, device=device)

        def cut(env, first, length):  # [K] each -> [K, L], zeros past each length
            keep = offsets < length[:, None]
            index = (first[:, None] + offsets).clamp(max=L + F - 1)
            return timeline[env[:, None], index].apply(
                lambda v: torch.where(keep.view(*keep.shape, *([1] * (v.dim() - 2))), v, torch.zeros((), dtype=v.dtype, device=v.device)))

        finished = None
        if bool(done.any()):
            t, env = done.t().nonzero(as_tuple=True)  # in the order they ended: frame, then env
            finished = cut(env, start[env, t], place[env, t] + 1)
        # what is left of each env's episode after the batch
        first = torch.where(last_end[:, -1] < 0, 0, self._cursor + last_end[:, -1] + 1)
        length = self._cursor + F - first
        self._buffer = cut(rows[:, 0], first, length)
        self._cursor = length
        return finished
