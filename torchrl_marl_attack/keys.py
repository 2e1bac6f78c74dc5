"""The TensorDict keys every module of the pipeline reads and writes, in one place.

The team's entries live under the group ``"agents"`` (TorchRL's multi-agent layout: VMAS, PettingZoo and
the combat env alike); what an attack adds lives under ``"attack"``, what a defence adds under
``"detector"``. A module that reads another's output imports the key from here, never spells it again::

    >>> from torchrl_marl_attack import keys
    >>> keys.OBS_KEY, keys.TARGET_KEY
    (('agents', 'observation'), ('attack', 'target_action'))
"""

from __future__ import annotations

__all__ = ["GROUP", "OBS_KEY", "MASK_KEY", "ACTION_KEY", "VALUE_KEY", "SCORE_KEY", "CHOSEN_KEY", "HIDDEN_KEY",
           "STATE_KEY", "TARGET_KEY", "VICTIM_MASK_KEY", "ADVERSARY_VALUE_KEY", "SCHEDULED_KEY", "FORCED_KEY",
           "COLLECTOR_MASK_KEY", "DETECTOR_SCORE_KEY", "DETECTOR_FLAG_KEY", "DETECTOR_SURPRISAL_KEY"]

#: the team's group of agents
GROUP = "agents"
#: each agent's observation [*B, A, D]
OBS_KEY = (GROUP, "observation")
#: each agent's legal actions [*B, A, n] bool
MASK_KEY = (GROUP, "action_mask")
#: each agent's action [*B, A] (indices)
ACTION_KEY = (GROUP, "action")
#: each agent's scores over its actions (Q-values or logits) [*B, A, n], read by the targets
VALUE_KEY = (GROUP, "action_value")
SCORE_KEY = VALUE_KEY
#: the score of each agent's chosen action [*B, A, 1] (the mixer's input)
CHOSEN_KEY = (GROUP, "chosen_action_value")
#: the agents' GRU state [*B, A, H], carried to the next step
HIDDEN_KEY = (GROUP, "rnn_hidden")
#: the global state (the mixer's and the learned adversaries' input)
STATE_KEY = "state"

#: the target policy's choice for the victim [*B] (step 1 of the attack)
TARGET_KEY = ("attack", "target_action")
#: the victim's legal actions as the target policy saw them [*B, n]
VICTIM_MASK_KEY = ("attack", "victim_action_mask")
#: a learned target's Q-values for the victim's actions (higher: worse for the team), read by the learned timing
ADVERSARY_VALUE_KEY = ("attack", "adversary_value")
#: whether this step of each battle is attacked [*B] (a timed attack)
SCHEDULED_KEY = ("attack", "scheduled")
#: agents whose action an attacker chose [*B, A] (adversarial training)
FORCED_KEY = ("attack", "forced")

#: the valid (non-padding) steps of padded episodes [B, T]
COLLECTOR_MASK_KEY = ("collector", "mask")

#: the detector's entries [*B, A]: its running score, its flag, each step's surprisal
DETECTOR_SCORE_KEY, DETECTOR_FLAG_KEY, DETECTOR_SURPRISAL_KEY = \
    ("detector", "score"), ("detector", "flag"), ("detector", "surprisal")
