"""Teams: the protocol every attack piece reads, and its adapters (see :mod:`~torchrl_marl_attack.teams.protocol`).

* :class:`~torchrl_marl_attack.pretrained.Team`: this project's QMIX checkpoints;
* :class:`TorchRLTeam`: any TorchRL / tensordict policy module (value-based, policy-based, recurrent);
* :func:`load_pymarl_team`: a pymarl / EPyMARL ``agent.th`` + ``mixer.th`` (:mod:`~torchrl_marl_attack.teams.pymarl`);
* :class:`ContinuousTeam`: a TorchRL actor with continuous actions (:mod:`torchrl_marl_attack.attacks.continuous`);
* :func:`load_benchmarl_team`: a BenchMARL policy exported as data (:mod:`~torchrl_marl_attack.teams.benchmarl`);
* :func:`as_team` / :func:`team_source`: every accepted form of ``team=``.
"""

from torchrl_marl_attack.teams.protocol import (ACTION_KEY, CHOSEN_KEY, GROUP, MASK_KEY, OBS_KEY, SCORE_KEY,
                                                TeamMismatchError, TeamProtocol, state_fingerprint)
from torchrl_marl_attack.teams.resolve import TEAM_FORMS, TeamSource, as_team, import_factory, load_state_dict_file, team_source
from torchrl_marl_attack.teams.benchmarl import load_benchmarl_team
from torchrl_marl_attack.teams.continuous import ContinuousTeam
from torchrl_marl_attack.teams.pymarl import convert_pymarl_team, export_pymarl_team, load_pymarl_team, read_pymarl_config
from torchrl_marl_attack.teams.torchrl_team import TorchRLTeam, score_part

__all__ = ["TeamProtocol", "TeamMismatchError", "TorchRLTeam", "TeamSource", "as_team", "team_source", "score_part",
           "import_factory", "load_state_dict_file", "state_fingerprint", "TEAM_FORMS", "GROUP", "OBS_KEY", "MASK_KEY",
           "ACTION_KEY", "SCORE_KEY", "CHOSEN_KEY", "load_pymarl_team", "convert_pymarl_team", "export_pymarl_team",
           "read_pymarl_config", "load_benchmarl_team", "ContinuousTeam"]
