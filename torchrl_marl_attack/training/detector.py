"""The detector's training and calibration, beside the other training loops.

:func:`train_detector` fits a :class:`~torchrl_marl_attack.defences.BehaviourDetector` to clean battles of the
``train`` stream; :func:`calibrate_detector` sets its threshold from clean battles of the ``select`` stream, so
that the report's battles (``report`` stream) never meet either.
"""

from __future__ import annotations

import math
import time

import torch

from torchrl_marl_attack.defences.detector import (SCORE_KEY, BehaviourDetector, BehaviourModel, _battle_scores,
                                                   _clean_battles, _log_probs)

__all__ = ["train_detector", "calibrate_detector"]


def train_detector(team: str, *, episodes: int = 2000, validation: float = 0.1, epochs: int = 30, batch: int = 64,
                   lr: float = 1e-3, hidden_size: int = 64, window: int = 10, seed: int = 0, parallel: int = 500,
                   device="cpu", progress: bool = True) -> tuple[BehaviourDetector, dict]:
    """A :class:`BehaviourDetector` (threshold not yet set) trained on ``episodes`` clean battles of ``team``
    (any form of ``team=`` with a discrete action, :mod:`torchrl_marl_attack.teams.resolve`).

    The battles are those of ``seed`` in the ``train`` stream (the report's and the calibration's
    streams never meet them); ``validation`` of them are held out for the accuracy it reports.
    Returns the detector and ``{"train_accuracy", "validation_accuracy", "episodes", "wall_s"}``.
    """
    if not 0 < validation < 1:
        raise ValueError(f"validation (the held-out share of battles) must be in (0, 1), got {validation!r}")
    start = time.perf_counter()
    result, env = _clean_battles(team, episodes, seed, "train", parallel, device)
    rec = result.records
    state, actions, mask = rec["state"], rec[("agents", "action")], rec[("agents", "action_mask")]
    T = state.shape[1]
    valid = torch.arange(T)[None] < result.lengths[:, None]  # [N, T]
    mask = mask | ~valid[..., None, None]  # padding: anything goes (masked out of the loss anyway)
    n_val = max(1, int(round(validation * len(state))))
    model = BehaviourModel(state.shape[-1], actions.shape[-1], mask.shape[-1], hidden_size).to(device)
    optimiser = torch.optim.Adam(model.parameters(), lr=lr)
    g = torch.Generator().manual_seed(seed)

    def accuracy(rows) -> float:
        with torch.no_grad():
            logits = model.unroll(state[rows].to(device), actions[rows].to(device))
            right = (_log_probs(logits, mask[rows].to(device)).argmax(-1) == actions[rows].to(device))
            v = valid[rows].to(device)[..., None].expand_as(right)
            return float(right[v].float().mean())

    train_rows = torch.arange(n_val, len(state))
    bar = range(epochs)
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(bar, desc="detector", unit="epoch")
    for _ in bar:
        for chunk in train_rows[torch.randperm(len(train_rows), generator=g)].split(batch):
            s, a, m, v = (x[chunk].to(device) for x in (state, actions, mask, valid))
            longest = int(v.sum(1).max())
            logp = _log_probs(model.unroll(s[:, :longest], a[:, :longest]), m[:, :longest])
            nll = -logp.gather(-1, a[:, :longest].unsqueeze(-1)).squeeze(-1)  # [b, t, A]
            loss = (nll * v[:, :longest, None]).sum() / (v[:, :longest].sum() * a.shape[-1])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
    model.eval()
    stats = {"episodes": episodes, "validation_episodes": n_val, "epochs": epochs,
             "train_accuracy": accuracy(train_rows[:500]), "validation_accuracy": accuracy(torch.arange(n_val)),
             "wall_s": time.perf_counter() - start}
    return BehaviourDetector(model, window=window).to(device), stats


def calibrate_detector(detector: BehaviourDetector, team: str, *, false_alarm: float = 0.05, episodes: int = 1000,
                       seed: int = 0, parallel: int = 500, device="cpu") -> dict:
    """Sets ``detector.threshold`` so that at most ``false_alarm`` of clean ``select``-stream battles are flagged."""
    if not 0 < false_alarm < 1:
        raise ValueError(f"false_alarm must be in (0, 1), got {false_alarm!r}")
    detector.threshold = math.inf
    result, _ = _clean_battles(team, episodes, seed, "select", parallel, device, detector)
    battle, _ = _battle_scores(result.records[SCORE_KEY], result.lengths)
    ordered = battle.sort().values
    k = int(math.floor((1 - false_alarm) * len(ordered)))  # flag only scores above the k-th clean battle's
    threshold = float(ordered[min(k, len(ordered) - 1)]) + 1e-6
    detector.threshold = threshold
    return {"threshold": threshold, "false_alarm": false_alarm, "episodes": episodes, "stream": "select", "seed": seed,
            "select_false_alarm_rate": float((battle >= threshold).float().mean())}
