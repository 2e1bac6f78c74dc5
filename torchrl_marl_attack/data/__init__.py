"""Data plumbing between collectors and losses."""

from torchrl_marl_attack.data.episodes import EPISODE_KEYS, EpisodeAssembler

__all__ = ["EPISODE_KEYS", "EpisodeAssembler"]
