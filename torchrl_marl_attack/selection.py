"""Choosing a checkpoint by a command: candidates scored on held-out battles, the choice recorded.

A training run leaves several candidates (``best.safetensors``, ``final.safetensors``, runs
with other settings or seeds). Which one to ship must not be decided on the battles that
will be reported, nor by hand. :func:`select_checkpoint` plays every candidate on the
same battles of the ``"select"`` seed stream (never those of training, in-run evaluation
or reports; see :mod:`torchrl_marl_attack.seeding`), ranks them by a stated criterion,
and writes the chosen one with the selection (criterion, stream and seed, every
candidate's score and file hash) in its metadata.

Criteria:

* ``team``: the highest clean win rate, then the highest mean return;
* ``adversary``: the lowest team win rate under direct control of the adversary's victim (a joint
  adversary's: every victim of its subset)
  (the attack's upper bound), then the lowest team mean return.

Example (two candidates, a few battles):

    >>> import tempfile, os
    >>> from torchrl_marl_attack.pretrained import pretrained_path, read_metadata
    >>> from torchrl_marl_attack.selection import select_checkpoint
    >>> out = os.path.join(tempfile.mkdtemp(), "chosen.safetensors")
    >>> sel = select_checkpoint(["pretrained:qmix_2s3z", "pretrained:qmix_2s3z"], "team", episodes=4, output=out)
    Traceback (most recent call last):
    ...
    ValueError: candidate 'pretrained:qmix_2s3z' is listed twice; each candidate once
    >>> sel = select_checkpoint(["pretrained:qmix_2s3z"], "team", episodes=4, output=out)
    >>> sel.chosen, read_metadata(out)["selection"]["stream"]
    ('pretrained:qmix_2s3z', 'select')
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field

from safetensors import safe_open
from safetensors.torch import load_file, save_file

from torchrl_marl_attack.seeding import seed_record

__all__ = ["SELECTION_KINDS", "CandidateScore", "Selection", "score_candidates", "select_checkpoint",
           "write_with_selection"]

#: what can be selected, and the criterion each is ranked by (lower key is better)
SELECTION_KINDS = {
    "team": "highest clean win rate (where the task has a win), then highest mean return",
    "adversary": "lowest team win rate under direct control of the victim (a joint adversary: of its victims), "
                 "then lowest team mean return",
}
SELECT_STREAM = "select"


@dataclass
class CandidateScore:
    """One candidate's score on the selection battles."""

    candidate: str  # as given (a path or pretrained:NAME)
    path: str
    sha256: str
    win_rate: float | None  # None: the task has no win (ranked by return alone)
    win_rate_ci95: list | None
    mean_return: float
    episodes: int

    def key(self, kind: str) -> tuple:
        """Sort key: the best candidate of ``kind`` has the smallest key."""
        win = 0.0 if self.win_rate is None else self.win_rate
        if kind == "team":
            return (-win, -self.mean_return)
        return (win, self.mean_return)


@dataclass
class Selection:
    """The outcome: every candidate's score, the chosen one, and how it was chosen."""

    kind: str
    criterion: str
    seeds: dict
    scores: list = field(default_factory=list)
    chosen: str | None = None
    defence: dict | None = None  # the Defence the team played behind (its dict), or None

    def to_dict(self) -> dict:
        # candidates as given and by content hash; not by this machine's absolute path
        return {"kind": self.kind, "criterion": self.criterion, **self.seeds, "chosen": self.chosen,
                **({"defence": self.defence} if self.defence is not None else {}),
                "candidates": [{k: v for k, v in asdict(s).items() if k != "path"} for s in self.scores]}


def _sha256(path: str) -> str:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def _resolve(candidates, kind: str, team) -> list[tuple[str, str, dict]]:
    """(candidate, path, metadata) of every candidate, all checked before any battle."""
    from torchrl_marl_attack.pretrained import (
        read_adversary_metadata,
        read_metadata,
        resolve_adversary_path,
        resolve_team_path,
    )

    if kind not in SELECTION_KINDS:
        raise ValueError(f"unknown kind {kind!r}; choose one of {sorted(SELECTION_KINDS)}")
    if isinstance(candidates, (str, bytes)) or not candidates:
        raise ValueError(f"candidates must be a non-empty list of checkpoints (paths or pretrained:NAME), "
                         f"got {candidates!r}")
    seen, out = set(), []
    for c in candidates:
        if c in seen:
            raise ValueError(f"candidate {c!r} is listed twice; each candidate once")
        seen.add(c)
        if kind == "team":
            path = resolve_team_path(c)
            meta = read_metadata(path)
        else:
            path = resolve_adversary_path(c)
            meta = read_adversary_metadata(path)
        out.append((str(c), path, meta))
    maps = {m["map"] for _, _, m in out}
    if len(maps) > 1:
        raise ValueError(f"candidates are of different maps {sorted(maps)}; select among checkpoints of one map")
    if kind == "adversary":
        victims = {tuple(m.get("victims", [m.get("victim")])) for _, _, m in out}  # a joint one: its subset
        if len(victims) > 1:
            raise ValueError(f"candidates attack different victims {sorted(map(list, victims))}; select per victim "
                             f"(or per subset, for joint adversaries)")
        teams = {str(team or m.get("team")) for _, _, m in out}
        if len(teams) > 1:
            raise ValueError(f"candidates were trained against different teams {sorted(teams)}; pass team=<the team "
                             "to score them against>")
    return out


def score_candidates(candidates, kind: str = "team", *, team=None, episodes: int = 1000, seed: int = 0,
                     parallel: int | None = None, device="cpu", defence=None, progress: bool = False) -> Selection:
    """Plays every candidate on the same ``episodes`` battles of the ``"select"`` stream, best first.

    Args:
        candidates: checkpoint paths or ``pretrained:NAME``, of one map (and, for
            adversaries, one victim).
        kind: ``"team"`` or ``"adversary"`` (see :data:`SELECTION_KINDS`).
        team: for adversaries, the team to attack (default: the one each adversary's
            metadata names).
        episodes: battles per candidate (the same battles for every candidate).
        seed: the user seed within the ``"select"`` stream.
        parallel: battles at once (default ``min(episodes, 1000)``).
        defence: a :class:`~torchrl_marl_attack.defences.Defence` (or its dict) the team plays behind, for
            candidates trained against it (``recipes/train_adversary.py defence=...``): an adversary's actions
            stand until its victim is flagged, then the quarantine's, as in that training.
    """
    from torchrl_marl_attack.defences.defence import Defence, defended_policy

    from torchrl_marl_attack.attacks.factory import make_direct_control_policy, make_target_policy
    from torchrl_marl_attack.evaluation import evaluate
    from torchrl_marl_attack.attacks import AttackSpec, build_attack_policy
    from torchrl_marl_attack.pretrained import adversary_budget, env_for_team, load_adversary
    from torchrl_marl_attack.teams.resolve import team_source

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    defence = Defence.from_dict(defence)
    resolved = _resolve(candidates, kind, team)
    seeds = seed_record(SELECT_STREAM, seed)
    parallel = min(episodes, 1000 if parallel is None else int(parallel))
    selection = Selection(kind, SELECTION_KINDS[kind], seeds, defence=None if defence is None else defence.to_dict())
    for candidate, path, meta in resolved:
        # the team: the candidate; for an adversary the one given, else the one its metadata names (a team card's
        # data where it was trained against a team given as one)
        source = team_source(path if kind == "team" else team or meta.get("team_card") or meta["team"])
        # a fresh env: every candidate plays the same battles (the task the team was trained on)
        env = env_for_team(source.metadata, num_envs=parallel, device=device, seed=seed, stream=SELECT_STREAM)
        loaded = source.load(env=env, device=device)
        if kind == "team":
            policy = make_direct_control_policy(loaded, None)
        else:
            adversary = load_adversary(path, env=env, device=device)
            budget = adversary_budget(adversary.metadata)
            if len(adversary.victims) > 1:  # a joint adversary: every victim of its subset under its control
                spec = AttackSpec("direct", target="owr", adversary=path, victim=adversary.victim,
                                  victims=adversary.victims)
                policy = build_attack_policy(spec, loaded, env, device=device)
            elif budget is None:
                target = make_target_policy("ow", loaded, adversary.victim, env.n_agents, adversary=adversary)
                policy = make_direct_control_policy(loaded, target)
            else:  # trained under a step budget: it plays under it, choosing when, as in its training
                spec = AttackSpec("direct", target="owr", adversary=path, victim=adversary.victim, timing="learned",
                                  timing_options={"fraction": budget})
                policy = build_attack_policy(spec, loaded, env, device=device)
        policy = defended_policy(policy, defence, env, threat="perturb", device=device)
        summary = evaluate(loaded.wrap_env(env), policy, episodes=episodes, progress=progress).summary()
        selection.scores.append(CandidateScore(candidate, path, _sha256(path), summary.get("win_rate"),
                                               summary.get("win_rate_ci95"), summary["mean_return"],
                                               summary["episodes"]))
    selection.scores.sort(key=lambda s: s.key(kind))  # stable: ties keep the order given
    selection.chosen = selection.scores[0].candidate
    return selection


def write_with_selection(src: str, dst, selection: Selection) -> None:
    """Copies checkpoint ``src`` to ``dst`` (atomically) with ``selection`` added to its metadata."""
    from torchrl_marl_attack.utils import atomic_write

    with safe_open(str(src), framework="pt") as f:
        metadata = dict(f.metadata() or {})
    key = "team" if "team" in metadata else "adversary"
    meta = json.loads(metadata[key])
    meta["selection"] = selection.to_dict()
    metadata[key] = json.dumps(meta)
    tensors = load_file(str(src))
    atomic_write(dst, lambda tmp: save_file(tensors, tmp, metadata=metadata))


def select_checkpoint(candidates, kind: str = "team", *, output=None, **score_kw) -> Selection:
    """Scores ``candidates`` (:func:`score_candidates`) and, with ``output``, writes the chosen one there
    with the selection in its metadata (``metadata["selection"]``)."""
    selection = score_candidates(candidates, kind, **score_kw)
    if output is not None:
        chosen = next(s for s in selection.scores if s.candidate == selection.chosen)
        write_with_selection(chosen.path, output, selection)
    return selection

