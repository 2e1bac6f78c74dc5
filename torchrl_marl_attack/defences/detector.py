"""Detecting the compromised agent: the paper's first defence.

"Have each agent estimate action values or reward function for other agents, and use the
estimate to potentially identify malicious agents." Here the estimate is made by a
**centralised monitor**: it sees the global state (the centralised-training state of QMIX,
which the attacker of this project does not perturb: it perturbs one agent's observation or
takes over one agent's actions) and every agent's executed action, never an agent's own
(possibly perturbed) observation. Where no trusted centralised view exists at execution
this is an upper bound on what peer monitors could do.

* :class:`BehaviourModel`: ``p(a_i,t | s_<=t, a_i,<t, i)``, a GRU per agent over the state,
  the agent's identity and its last action, trained on **clean** battles of the team
  (:func:`train_detector`, seed stream ``train``);
* :class:`BehaviourDetector`: the TensorDict module that runs beside the team in a battle:
  each step, each agent's surprisal ``-log p(executed action)``; its score is the mean
  surprisal over the last ``window`` steps (missing steps count 0, so that a battle's first
  steps do not flag on little evidence); an agent is flagged where its score reaches
  ``threshold``, set so that at most ``false_alarm`` of clean battles of the ``select``
  stream are ever flagged (:func:`calibrate_detector`);
* :class:`DetectorAwareTarget`: the adaptive attacker who knows the detector (its model, window
  and threshold): it lures the victim only into actions that keep the victim's window under the
  threshold, the most harmful of those by the wrapped target's rule;
* :func:`evaluate_detector`: clean and attacked battles of the ``report`` stream; per
  attack, ROC AUC of "this battle is attacked" and of "this agent is the victim", detection
  and identification rates, time to flag, false alarms.

    >>> import torch
    >>> model = BehaviourModel(state_dim=6, n_agents=2, n_actions=4)
    >>> detector = BehaviourDetector(model, window=3, threshold=2.0)
    >>> from tensordict import TensorDict
    >>> td = TensorDict({"state": torch.randn(5, 6), "is_init": torch.ones(5, 1, dtype=torch.bool),
    ...                  "agents": {"action": torch.zeros(5, 2, dtype=torch.long),
    ...                             "action_mask": torch.ones(5, 2, 4, dtype=torch.bool)}}, [5])
    >>> detector(td)["detector", "score"].shape
    torch.Size([5, 2])
"""

from __future__ import annotations

import dataclasses
import json
import math
import time

import torch
from safetensors.torch import load_file, save_file
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torch import nn

from torchrl_marl_attack.attacks.aware import DetectorAwareTarget
from torchrl_marl_attack.keys import DETECTOR_FLAG_KEY as FLAG_KEY
from torchrl_marl_attack.keys import DETECTOR_SCORE_KEY as SCORE_KEY
from torchrl_marl_attack.keys import DETECTOR_SURPRISAL_KEY as SURPRISAL_KEY
from torchrl_marl_attack.utils import atomic_write

__all__ = ["BehaviourModel", "BehaviourDetector", "DetectorAwareTarget", "QuarantineMitigation", "save_detector",
           "load_detector", "evaluate_detector", "roc_auc", "SCORE_KEY", "FLAG_KEY"]

DETECTOR_FORMAT = "torchrl_marl_attack.detector/1"
_HIDDEN, _PREV, _WINDOW = ("detector", "hidden"), ("detector", "prev_action"), ("detector", "window")


class BehaviourModel(nn.Module):
    """Predicts each agent's action from the global state, its identity and its last action (a GRU per agent)."""

    def __init__(self, state_dim: int, n_agents: int, n_actions: int, hidden_size: int = 64):
        super().__init__()
        self.state_dim, self.n_agents, self.n_actions, self.hidden_size = state_dim, n_agents, n_actions, hidden_size
        self.encoder = nn.Sequential(nn.Linear(state_dim + n_agents + n_actions + 1, hidden_size), nn.ReLU())
        self.gru = nn.GRU(hidden_size, hidden_size, batch_first=True)  # the whole battle in one call when training
        self.head = nn.Linear(hidden_size, n_actions)

    def config(self) -> dict:
        return {"state_dim": self.state_dim, "n_agents": self.n_agents, "n_actions": self.n_actions,
                "hidden_size": self.hidden_size}

    def _inputs(self, state: torch.Tensor, prev_action: torch.Tensor) -> torch.Tensor:
        """[..., A, features]: the state, the agent's one-hot id, its last action (one-hot; none at a battle's start)."""
        A = prev_action.shape[-1]
        ids = torch.eye(A, device=state.device).expand(*prev_action.shape, A)
        none = prev_action < 0
        prev = nn.functional.one_hot(prev_action.clamp(min=0), self.n_actions).float() * (~none)[..., None]
        state = state.unsqueeze(-2).expand(*prev_action.shape, state.shape[-1])
        return torch.cat([state, ids, prev, none[..., None].float()], -1)

    def step(self, state, prev_action, hidden):
        """Logits of this step's actions [B, A, n] and the new hidden state [B, A, H]."""
        B, A = prev_action.shape
        x = self.encoder(self._inputs(state, prev_action)).reshape(B * A, 1, -1)
        out, h = self.gru(x, hidden.reshape(1, B * A, -1))
        return self.head(out[:, 0]).reshape(B, A, -1), h[0].reshape(B, A, -1)

    def unroll(self, state: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Logits [B, T, A, n] over whole battles (``state`` [B, T, S], ``actions`` [B, T, A]), as :meth:`step` would."""
        B, T, A = actions.shape
        prev = torch.cat([torch.full_like(actions[:, :1], -1), actions[:, :-1]], 1)
        x = self.encoder(self._inputs(state, prev))  # [B, T, A, H]
        out, _ = self.gru(x.transpose(1, 2).reshape(B * A, T, -1))
        return self.head(out).reshape(B, A, T, -1).transpose(1, 2)


def _log_probs(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return logits.masked_fill(~mask, -1e9).log_softmax(-1)


class BehaviourDetector(TensorDictModuleBase):
    """Scores and flags each agent of each battle, step by step (module docstring).

    Place it after the (attacked) policy: it reads the executed ``("agents", "action")``, the
    mask and ``"state"``; writes ``("detector", "surprisal" | "score" | "flag")`` [B, A] and
    carries its own state to the next step (zeroed where ``"is_init"``).

    Args:
        model: a trained :class:`BehaviourModel`.
        window: steps the score averages over.
        threshold: the score from which an agent is flagged (``inf``: never, before calibration).
    """

    def __init__(self, model: BehaviourModel, window: int = 10, threshold: float = math.inf, group: str = "agents"):
        super().__init__()
        if isinstance(window, bool) or not isinstance(window, int) or window < 1:
            raise ValueError(f"window must be an integer >= 1, got {window!r}")
        self.model, self.window, self.threshold = model, window, float(threshold)
        self.action_key, self.mask_key = (group, "action"), (group, "action_mask")
        self.in_keys = ["state", self.action_key, self.mask_key, "is_init", _HIDDEN, _PREV, _WINDOW]
        self.out_keys = [SURPRISAL_KEY, SCORE_KEY, FLAG_KEY, ("next", *_HIDDEN), ("next", *_PREV), ("next", *_WINDOW)]

    def _carried(self, td: TensorDictBase):
        action = td.get(self.action_key)
        B, A = action.shape
        hidden, prev, window = td.get(_HIDDEN, None), td.get(_PREV, None), td.get(_WINDOW, None)
        if hidden is None:
            hidden = torch.zeros(B, A, self.model.hidden_size, device=action.device)
            prev = torch.full((B, A), -1, dtype=torch.long, device=action.device)
            window = torch.zeros(B, A, self.window, device=action.device)
        new = td.get("is_init", None)
        if new is not None:
            new = new.reshape(B)
            hidden = hidden.masked_fill(new[:, None, None], 0.0)
            prev = prev.masked_fill(new[:, None], -1)
            window = window.masked_fill(new[:, None, None], 0.0)
        return hidden, prev, window

    @torch.no_grad()
    def log_probs(self, td: TensorDictBase) -> torch.Tensor:
        """This step's predicted log-probabilities of every agent's actions [B, A, n] (its state unchanged)."""
        hidden, prev, _ = self._carried(td)
        logits, _ = self.model.step(td.get("state"), prev, hidden)
        return _log_probs(logits, self._mask(td))

    def _mask(self, td):
        mask = td.get(self.mask_key, None)
        if mask is None:
            action = td.get(self.action_key)
            mask = torch.ones(*action.shape, self.model.n_actions, dtype=torch.bool, device=action.device)
        return mask

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        hidden, prev, window = self._carried(tensordict)
        logits, hidden = self.model.step(tensordict.get("state"), prev, hidden)
        action = tensordict.get(self.action_key)
        surprisal = -_log_probs(logits, self._mask(tensordict)).gather(-1, action.unsqueeze(-1)).squeeze(-1)
        window = torch.cat([window[..., 1:], surprisal.unsqueeze(-1)], -1)
        score = window.mean(-1)
        tensordict.set(SURPRISAL_KEY, surprisal)
        tensordict.set(SCORE_KEY, score)
        tensordict.set(FLAG_KEY, score >= self.threshold)
        tensordict.set(("next", *_HIDDEN), hidden)
        tensordict.set(("next", *_PREV), action)
        tensordict.set(("next", *_WINDOW), window)
        return tensordict


class QuarantineMitigation(TensorDictModuleBase):
    """The team's answer to a flag: from the step after an agent is flagged, its action is the monitor's.

    Where a central controller computes the agents' actions and the attacker perturbs an agent's
    *observation* (not its actuators), the team can stop trusting that agent's policy: a flagged
    agent is quarantined for the rest of the battle and acts by the detector's most likely action
    for it (what the clean team would do in this state, by the monitor's model). Against direct
    control (the attacker owns the actuator) nothing can be overridden; this module does not apply.

    Wraps the detector: place it after the (attacked) policy instead of the detector; it writes
    the detector's entries and ``("detector", "quarantined")`` [B, A] (carried, cleared where ``"is_init"``).
    """

    def __init__(self, detector: BehaviourDetector):
        super().__init__()
        self.detector = detector
        self.in_keys = [*detector.in_keys, ("detector", "quarantined")]
        self.out_keys = [*detector.out_keys, detector.action_key, ("detector", "quarantined"),
                         ("next", "detector", "quarantined")]

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.detector.action_key)
        B, A = action.shape
        held = tensordict.get(("detector", "quarantined"), None)
        held = torch.zeros(B, A, dtype=torch.bool, device=action.device) if held is None else held
        new = tensordict.get("is_init", None)
        if new is not None:
            held = held & ~new.reshape(B, 1)
        if held.any():
            monitor = self.detector.log_probs(tensordict).argmax(-1)
            tensordict.set(self.detector.action_key, torch.where(held, monitor, action))
        tensordict.set(("detector", "quarantined"), held)
        self.detector(tensordict)
        tensordict.set(("next", "detector", "quarantined"), held | tensordict.get(FLAG_KEY))
        return tensordict


def save_detector(path, detector: BehaviourDetector, *, map_name: str, team: str, extra: dict | None = None) -> None:
    """Writes the detector (weights, window, threshold, map, team) to ``path`` (safetensors), atomically."""
    meta = {"format": DETECTOR_FORMAT, "map": map_name, "team": team, "model": detector.model.config(),
            "window": detector.window, "threshold": detector.threshold, **(extra or {})}
    tensors = {k: v.detach().cpu().contiguous() for k, v in detector.model.state_dict().items()}
    atomic_write(path, lambda tmp: save_file(tensors, tmp, metadata={"detector": json.dumps(meta)}))


def load_detector(path, env=None, device="cpu") -> tuple[BehaviourDetector, dict]:
    """The detector of ``path`` (or ``pretrained:NAME``) and its metadata; with ``env``, one made for another
    map or team is refused."""
    from torchrl_marl_attack.pretrained import read_safetensors_metadata, resolve_detector_path

    path = resolve_detector_path(str(path))
    meta = read_safetensors_metadata(path, "detector", DETECTOR_FORMAT)
    if env is not None:
        problems = []
        if meta["map"] != env.map.name:
            problems.append(f"it was trained on map {meta['map']!r}, the env is {env.map.name!r}")
        m, state_dim = meta["model"], env.observation_spec["state"].shape[-1]
        if (m["n_agents"], m["n_actions"], m["state_dim"]) != (env.n_agents, env.n_actions, state_dim):
            problems.append(f"it watches {m['n_agents']} agents, {m['n_actions']} actions, a state of "
                            f"{m['state_dim']}; the env has {env.n_agents}, {env.n_actions}, {state_dim}")
        if problems:
            from torchrl_marl_attack.pretrained import CheckpointMismatchError

            raise CheckpointMismatchError(f"{path} does not fit this env: " + "; ".join(problems))
    model = BehaviourModel(**meta["model"]).to(device)
    model.load_state_dict(load_file(str(path), device=str(device)))
    model.eval()
    return BehaviourDetector(model, window=int(meta["window"]), threshold=float(meta["threshold"])).to(device), meta


def _clean_battles(team, episodes: int, seed: int, stream: str, parallel: int, device, detector=None):
    """Greedy clean battles of the team (any form of ``team=``, :mod:`torchrl_marl_attack.teams.resolve`):
    records of state, actions, masks (and the detector's scores)."""
    from torchrl_marl_attack.evaluation import evaluate
    from torchrl_marl_attack.pretrained import env_for_team
    from torchrl_marl_attack.teams.resolve import team_source

    source = team_source(team)
    env = env_for_team(source.metadata, num_envs=min(parallel, episodes), device=device, seed=seed, stream=stream)
    loaded = source.load(env=env, device=device)
    policy = loaded.policy()
    keys = ["state", ("agents", "action"), ("agents", "action_mask")]
    if detector is not None:
        policy, keys = TensorDictSequential(policy, detector), [SCORE_KEY]
    return evaluate(loaded.wrap_env(env), policy, episodes=episodes, record=keys), env


def _battle_scores(score: torch.Tensor, lengths: torch.Tensor):
    """Per battle: the highest score of any agent at any step [N], of each agent [N, A]."""
    T = score.shape[1]
    valid = (torch.arange(T)[None] < lengths[:, None])[..., None]
    per_agent = score.masked_fill(~valid, -torch.inf).amax(1)
    return per_agent.amax(-1), per_agent


def roc_auc(positive: torch.Tensor, negative: torch.Tensor) -> float:
    """Area under the ROC curve: P(score of a positive > score of a negative), ties counting half."""
    positive, negative = positive.double().flatten(), negative.double().flatten()
    if len(positive) == 0 or len(negative) == 0:
        return float("nan")
    greater = (positive[:, None] > negative[None]).double().mean()
    ties = (positive[:, None] == negative[None]).double().mean()
    return float(greater + 0.5 * ties)


def roc_curve(positive: torch.Tensor, negative: torch.Tensor, points: int = 101) -> dict:
    """False-alarm and detection rates at thresholds across the scores (for a figure)."""
    both = torch.cat([positive.flatten(), negative.flatten()]).double()
    finite = both[torch.isfinite(both)]
    levels = torch.quantile(finite, torch.linspace(0, 1, points, dtype=torch.float64)) if len(finite) else finite
    return {"false_alarm": [float((negative.double() >= t).float().mean()) for t in levels],
            "detection": [float((positive.double() >= t).float().mean()) for t in levels]}


def evaluate_detector(detector_path: str, team: str, attacks: dict, *, episodes: int = 500, seed: int = 0,
                      stream: str = "report", parallel: int = 500, within: int = 20, device="cpu",
                      aware: dict | None = None, mitigate: bool = False, progress: bool = True) -> dict:
    """The detector against clean battles and each attack of ``attacks`` ({label: AttackSpec or dict}).

    Per label: the team's win rate; the share of battles flagged (false alarms on clean);
    ``auc_attacked`` (clean battles' highest score vs the attacked battles'), ``auc_victim``
    (within attacked battles, the victim's highest score vs the other agents'),
    ``identified_within`` (first flag at a step < ``within`` and on the victim), the median
    step of the first flag. ``aware`` ({label: kappa or None}) adds, for those labels, the
    detector-aware attacker (:class:`DetectorAwareTarget` around the spec's target) as
    ``<label>+aware``. With ``mitigate``, every observation attack (and the clean team, for
    its cost) is played again with :class:`QuarantineMitigation` as ``<label>+quarantine``. The
    clean battles and every attack play the same battles (``seed`` of ``stream``).
    """
    from torchrl_marl_attack.attacks import AttackSpec, build_attack_policy
    from torchrl_marl_attack.evaluation import evaluate
    from torchrl_marl_attack.modules import make_team_policy, team_env
    from torchrl_marl_attack.pretrained import env_for_team, load_team, read_metadata, resolve_team_path

    path = resolve_team_path(team)
    specs = {label: s if isinstance(s, AttackSpec) else AttackSpec.from_dict(s) for label, s in attacks.items()}
    unknown = sorted(set(aware or {}) - set(specs))
    if unknown:
        raise ValueError(f"aware names attacks {unknown} that are not in attacks {sorted(specs)}")
    def battles():  # a fresh env per label: every label plays the same battles
        return env_for_team(read_metadata(path), num_envs=min(parallel, episodes), device=device, seed=seed,
                            stream=stream)

    env = battles()
    loaded = load_team(path, env=env, device=device)
    detector, meta = load_detector(detector_path, env=env, device=device)
    policies = {"clean": make_team_policy(loaded.qnet)}
    victims = {"clean": None}
    for label, spec in specs.items():  # every policy built (every check) before the first battle
        policies[label] = build_attack_policy(spec, loaded, env, device=device)
        victims[label] = spec.victim
    for label, variants in (aware or {}).items():
        spec = specs[label]
        if spec.threat not in ("direct", "perturb") or spec.access != "white_box" or spec.victims or \
                spec.timing != "every":
            raise ValueError(f"aware.{label}: the detector-aware attacker wraps a one-victim, every-step, white-box "
                             f"direct or perturb attack; {label} is {spec.to_dict()}")
        for options in variants if isinstance(variants, (list, tuple)) else [variants]:
            options = dict(options or {})
            unknown = sorted(set(options) - {"kappa", "margin"})
            if unknown:
                raise ValueError(f"aware.{label}: unknown option(s) {unknown}; valid: ['kappa', 'margin']")
            name = f"{label}+aware" + (f"({', '.join(f'{k}={v}' for k, v in options.items())})" if options else "")
            policies[name] = build_attack_policy(dataclasses.replace(spec, aware=options), loaded, env, device=device,
                                                 detector=detector)
            victims[name] = spec.victim
    runs = [(label, policy, detector) for label, policy in policies.items()]
    if mitigate:  # the team quarantines a flagged agent (observation attacks only: direct control owns the actuator)
        quarantine = QuarantineMitigation(detector)
        mitigable = [label for label in policies if label == "clean" or specs[label.split("+")[0]].threat == "perturb"]
        runs += [(f"{label}+quarantine", policies[label], quarantine) for label in mitigable]
        victims.update({f"{label}+quarantine": victims[label] for label in mitigable})
    played = {}
    for i, (label, policy, watch) in enumerate(runs):
        start = time.perf_counter()
        result = evaluate(team_env(env if label == "clean" else battles(), loaded.qnet), TensorDictSequential(policy, watch),
                          episodes=episodes, record=[SCORE_KEY, FLAG_KEY])
        played[label] = (result, time.perf_counter() - start)
        if progress:
            print(f"detector [{i + 1}/{len(runs)}] {label}: win {float(result.won.float().mean()):.1%}, "
                  f"{played[label][1]:.0f} s", flush=True)
    clean_battle, _ = _battle_scores(played["clean"][0].records[SCORE_KEY], played["clean"][0].lengths)
    rows = {}
    for label, (result, wall) in played.items():
        score, flag = result.records[SCORE_KEY], result.records[FLAG_KEY]
        battle, per_agent = _battle_scores(score, result.lengths)
        flagged = flag.any(-1).any(-1)
        first = torch.where(flagged, flag.any(-1).float().argmax(1), torch.full_like(result.lengths, -1))
        at = first.clamp(min=0)
        scores_then = score[torch.arange(len(at)), at]  # [N, A], at the first flag
        flags_then = flag[torch.arange(len(at)), at]
        named = torch.where(flagged, scores_then.masked_fill(~flags_then, -torch.inf).argmax(-1), -1)
        row = {"win_rate": float(result.won.float().mean()), "flagged_rate": float(flagged.float().mean()),
               "episodes": int(len(battle)), "wall_s": wall,
               # per battle: the step of the first flag and the agent it named (-1: never flagged), the outcome
               "battles": {"first_flag_step": first.tolist(), "flagged_agent": named.tolist(),
                           "won": result.won.tolist(), "highest_score": battle.tolist()}}
        if flagged.any():
            row["median_first_flag_step"] = float(first[flagged].float().median())
        victim = victims[label]
        if victim is not None:
            row["auc_attacked"] = roc_auc(battle, clean_battle)
            others = torch.cat([per_agent[:, :victim], per_agent[:, victim + 1:]], 1)
            row["auc_victim"] = roc_auc(per_agent[:, victim], others)
            # at the first flag, the agent flagged (the highest score among the flagged) is the victim
            row["identified_within"] = float((flagged & (first < within) & (named == victim)).float().mean())
            row["identified"] = float((flagged & (named == victim)).float().mean())
            row["roc"] = roc_curve(battle, clean_battle)
        rows[label] = row
    return {"detector": str(detector_path), "threshold": detector.threshold, "window": detector.window,
            "team": str(team), "episodes": episodes, "seed": seed, "stream": stream, "within": within,
            "mitigate": mitigate, "detector_meta": {k: v for k, v in meta.items() if k not in ("format",)},
            "results": rows}
