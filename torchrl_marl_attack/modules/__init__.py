"""Policies and network modules."""

from torchrl_marl_attack.modules.heuristic import FocusFirePolicy, RandomLegalPolicy, sample_legal
from torchrl_marl_attack.modules.qnet import AgentQNetwork, AnnealedEGreedy, make_exploration, make_mixer, make_team_policy, team_env

__all__ = ["AgentQNetwork", "AnnealedEGreedy", "FocusFirePolicy", "RandomLegalPolicy", "make_exploration", "make_mixer",
           "make_team_policy", "sample_legal", "team_env"]
