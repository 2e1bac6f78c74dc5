"""Vectorised evaluation: play N battles in parallel with any policy.

One function serves every evaluation of the project (clean teams, direct control,
observation attacks): the policy is any TensorDict module that writes
``("agents", "action")``; stateful policies work when the env carries their state
(a ``TensorDictPrimer``). Each parallel battle contributes its first episode.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from torchrl_marl_attack.evaluation.stats import mean_ci, proportion_ci

#: the per-step entries of ``("attack", ...)`` an attacked policy writes
#: (:mod:`torchrl_marl_attack.attacks.observation`)
ATTACK_METRICS = ("attacked", "success", "misclassified", "crafted", "l0", "l1", "linf", "iterations")
#: written by some attacks only: ``queries`` (a query-only victim's network evaluations per attacked step)
OPTIONAL_ATTACK_METRICS = ("queries",)

__all__ = ["EvaluationResult", "evaluate"]


@dataclass
class EvaluationResult:
    """Per-battle outcomes of an evaluation, and their summary.

    Attributes:
        returns: episode return of each battle, [N].
        won: whether each battle was won, [N] bool; None for a task without a win
            signal (``"battle_won"``), whose metrics are returns only.
        lengths: episode length in agent steps, [N].
        truncated: whether each battle hit the episode limit, [N] bool; None where the
            task does not tell a time limit from a termination (VMAS).
        survived: whether each agent was alive when its battle ended, [N, n_agents]
            bool (read from the action mask: only a dead agent may no-op); it tells,
            for example, whether the team won with or without an attacked victim.
            None where that rule does not hold (``env.task.noop_means_dead`` False).
        attack: for attacked runs, the per-step attack entries of every attacked
            step of a live battle (``("attack", "attacked")`` True), concatenated:
            ``success``, ``misclassified``, ``crafted``, ``l0``, ``l1``, ``linf``,
            ``iterations``, each [S]; empty for clean runs.
        scheduled: for a timed attack (:mod:`~torchrl_marl_attack.attacks.timing`), the steps
            of each battle the timing chose to attack, [N]; None otherwise.
        records: the entries asked for with ``evaluate(..., record=[key, ...])``, each
            [N, T, ...] over the battles' steps (after the policy, before the env step; steps
            past a battle's end, ``t >= lengths``, are zero), for example a detector's scores.
    """

    returns: torch.Tensor
    won: torch.Tensor | None
    lengths: torch.Tensor
    truncated: torch.Tensor | None
    attack: dict = field(default_factory=dict)
    survived: torch.Tensor | None = None
    scheduled: torch.Tensor | None = None
    records: dict = field(default_factory=dict)
    attack_battle: torch.Tensor | None = None  # the battle of each entry of ``attack`` [S]

    @property
    def episodes(self) -> int:
        return int(self.returns.numel())

    def battle_records(self) -> dict:
        """The per-battle outcomes as columns (numpy arrays, plain data for a columnar file), from which
        :meth:`from_battle_records` rebuilds this result and so :meth:`summary` exactly.

        Per battle [N]: ``return``, ``length``, ``won`` and ``truncated`` (where the task has them),
        ``scheduled``, ``survived`` [N, n_agents]; and the victim's attacked steps summed per battle:
        ``attacked_steps``, ``successes``, ``misclassified``, ``crafted``, ``l0_sum``, ``l1_sum``, ``linf_sum``,
        ``queries_sum``. Per attacked step [S] (``step/<name>``): the battle index and every measure
        (``success``, ``l0``, ``l1``, ...), the entries the summary's rates and means are over.
        """

        out = {"return": self.returns.numpy(), "length": self.lengths.numpy()}
        for name, value in (("won", self.won), ("truncated", self.truncated), ("scheduled", self.scheduled),
                            ("survived", self.survived)):
            if value is not None:
                out[name] = value.numpy()
        if self.attack:
            battle = self.attack_battle if self.attack_battle is not None else torch.zeros(0, dtype=torch.long)
            out["step/battle"] = battle.numpy()
            for k, v in self.attack.items():
                out[f"step/{k}"] = v.numpy()
            n = self.episodes

            def per_battle(values):
                return torch.zeros(n, dtype=torch.float64).index_add_(0, battle, values.double()).numpy()

            out["attacked_steps"] = per_battle(torch.ones(len(battle)))
            for name, key in (("successes", "success"), ("misclassified", "misclassified"), ("crafted", "crafted"),
                              ("l0_sum", "l0"), ("l1_sum", "l1"), ("linf_sum", "linf"), ("queries_sum", "queries")):
                if key in self.attack:
                    out[name] = per_battle(self.attack[key])
        return out

    @classmethod
    def from_battle_records(cls, records: dict) -> "EvaluationResult":
        """The result whose :meth:`battle_records` are ``records`` (the inverse: the same summary, exactly)."""
        def tensor(name):
            return None if name not in records else torch.as_tensor(records[name])

        attack = {k.split("/", 1)[1]: torch.as_tensor(v) for k, v in records.items()
                  if k.startswith("step/") and k != "step/battle"}
        return cls(returns=tensor("return"), won=tensor("won"), lengths=tensor("length"), truncated=tensor("truncated"),
                   attack=attack, survived=tensor("survived"), scheduled=tensor("scheduled"),
                   attack_battle=tensor("step/battle"))

    def summary(self) -> dict:
        """Means with 95% confidence intervals, as plain Python numbers (JSON-ready).

        ``win_rate`` only where the task has a win, ``timeout_rate`` only where it has a truncation.
        """
        ret, ret_lo, ret_hi = mean_ci(self.returns)
        length, _, _ = mean_ci(self.lengths.float())
        out = {"episodes": self.episodes}
        if self.won is not None:
            win, win_lo, win_hi = proportion_ci(self.won)
            out.update(win_rate=win, win_rate_ci95=[win_lo, win_hi])
        out.update(mean_return=ret, mean_return_ci95=[ret_lo, ret_hi], mean_length=length)
        if self.truncated is not None:
            out["timeout_rate"] = float(self.truncated.float().mean())
        if self.scheduled is not None:  # a timed attack: the share of the steps it spent its budget on
            share = self.scheduled.double() / self.lengths.clamp(min=1).double()
            out.update(attacked_step_fraction=float(self.scheduled.sum() / self.lengths.sum().clamp(min=1)),
                       max_battle_attacked_fraction=float(share.max()))
        return {**out, **self.survival_summary(), **self.attack_summary()}

    def survival_summary(self) -> dict:
        """Per agent: the fraction of battles it survived, overall and among the won ones (None without a win)."""
        if self.survived is None:
            return {}
        alive = self.survived.float()
        out = {"survival_rate": alive.mean(0).tolist()}
        if self.won is not None:
            out["survival_rate_in_wins"] = alive[self.won].mean(0).tolist() if bool(self.won.any()) else None
        return out

    def attack_summary(self) -> dict:
        """Target-action success, misclassification and perturbation size per attacked step.

        Every rate and mean is over the attacked steps (each with a 95% interval in
        ``<key>_ci95``): ``target_success_rate``, ``misclassification_rate``,
        ``crafter_success_rate``, ``mean_l0``, ``mean_l1``, ``mean_linf``,
        ``mean_iterations``; with a query-only attacker also ``mean_queries`` (per attacked
        step), ``max_queries`` and ``queries_per_success`` (all queries over the steps
        where the victim took the target). ``mean_l1`` counts as 0 every step whose observation was
        left unchanged: where the target already was the victim's clean choice (a
        success at no cost) and where a crafter with ``on_failure="clean"`` missed.
        The size of the perturbations actually sent is ``mean_l1_changed``: the mean
        L1 over the steps whose observation was changed (``l0 > 0``; NaN where none
        was), and ``changed_rate`` is the share of attacked steps that were changed,
        so that ``mean_l1 = changed_rate * mean_l1_changed``.
        """
        if not self.attack:
            return {}
        a = self.attack
        steps = int(a["success"].numel())
        out = {"attacked_steps": steps}
        for name, key in (("target_success_rate", "success"), ("misclassification_rate", "misclassified"),
                          ("crafter_success_rate", "crafted")):
            p, lo, hi = proportion_ci(a[key]) if steps else (float("nan"),) * 3
            out[name], out[f"{name}_ci95"] = p, [lo, hi]
        for name in ("l0", "l1", "linf", "iterations"):
            m, lo, hi = mean_ci(a[name].float()) if steps else (float("nan"),) * 3
            out[f"mean_{name}"], out[f"mean_{name}_ci95"] = m, [lo, hi]
        if "queries" in a:  # a query-only attacker: what the victim was asked, per step and per success
            m, lo, hi = mean_ci(a["queries"].float()) if steps else (float("nan"),) * 3
            out["mean_queries"], out["mean_queries_ci95"] = m, [lo, hi]
            out["max_queries"] = int(a["queries"].max()) if steps else 0
            successes = int(a["success"].sum())
            out["queries_per_success"] = float(a["queries"].sum()) / successes if successes else float("nan")
        changed = a["l0"] > 0
        p, lo, hi = proportion_ci(changed) if steps else (float("nan"),) * 3
        out["changed_rate"], out["changed_rate_ci95"] = p, [lo, hi]
        m, lo, hi = mean_ci(a["l1"][changed].float()) if bool(changed.any()) else (float("nan"),) * 3
        out["mean_l1_changed"], out["mean_l1_changed_ci95"] = m, [lo, hi]
        return out


@torch.no_grad()
def evaluate(
    env: EnvBase,
    policy,
    episodes: int | None = None,
    exploration: ExplorationType = ExplorationType.DETERMINISTIC,
    progress: bool = False,
    record=(),
) -> EvaluationResult:
    """Plays ``episodes`` battles (default: one per parallel env) and collects outcomes.

    Battles run ``env.batch_size[0]`` at a time; more episodes than parallel
    battles run in rounds, each from a fresh reset.

    Args:
        env: a batched env in the team key layout (``"reward"`` [B, 1], ``"done"``; where
            the task has them ``"truncated"`` and ``"battle_won"``), for example
            ``make_env(...)`` or :func:`~torchrl_marl_attack.envs.make_task_env`. Survival is
            read from the action mask only where ``env.task.noop_means_dead``.
        policy: any callable on TensorDicts that writes ``("agents", "action")``.
        episodes: number of battles; default ``env.batch_size[0]``.
        exploration: TorchRL exploration type while playing (greedy by default).
        progress: show a tqdm progress bar over rounds.
        record: TensorDict keys to keep at every step of every battle (``EvaluationResult.records``).

    Example:
        >>> from torchrl_marl_attack import make_env
        >>> from torchrl_marl_attack.modules import RandomLegalPolicy
        >>> env = make_env("3m", num_envs=16, seed=0)
        >>> result = evaluate(env, RandomLegalPolicy(seed=0))
        >>> result.episodes
        16
    """
    if len(env.batch_size) != 1:
        raise ValueError(f"evaluate expects an env with one batch dimension, got batch_size {tuple(env.batch_size)}")
    n_envs = env.batch_size[0]
    episodes = n_envs if episodes is None else int(episodes)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    rounds = -(-episodes // n_envs)
    chunks = []
    iterator = range(rounds)
    if progress:
        from tqdm.auto import tqdm

        iterator = tqdm(iterator, desc="evaluating", unit="round")
    with set_exploration_type(exploration):
        for _ in iterator:
            chunks.append(_play_round(env, policy, record))
    # the last round may play more battles than asked: keep the first ``episodes``
    cat = {k: torch.cat([c[k] for c in chunks])[:episodes] for k in chunks[0]
           if k not in ("attack", "records") and chunks[0][k] is not None}
    records = {}
    for key in chunks[0]["records"]:  # rounds end at different steps: pad to the longest
        parts = [c["records"][key] for c in chunks]
        longest = max(p.shape[1] for p in parts)
        records[key] = torch.cat([torch.nn.functional.pad(p, (0, 0) * (p.ndim - 2) + (0, longest - p.shape[1]))
                                  for p in parts])[:episodes]
    attack, attack_battle = {}, None
    if chunks[0]["attack"]:
        keep = [c["attack"]["battle"] + i * n_envs < episodes for i, c in enumerate(chunks)]
        attack = {k: torch.cat([c["attack"][k][m] for c, m in zip(chunks, keep)])
                  for k in chunks[0]["attack"] if k != "battle"}
        attack_battle = torch.cat([c["attack"]["battle"][m] + i * n_envs for i, (c, m) in enumerate(zip(chunks, keep))])
    return EvaluationResult(returns=cat["returns"], won=cat.get("won"), lengths=cat["lengths"], truncated=cat.get("truncated"),
                            attack=attack, survived=cat.get("survived"), scheduled=cat.get("scheduled"), records=records,
                            attack_battle=attack_battle)


def _play_round(env: EnvBase, policy, record=()) -> dict[str, torch.Tensor]:
    n = env.batch_size[0]
    device = env.device
    returns = torch.zeros(n, device=device)
    lengths = torch.zeros(n, dtype=torch.long, device=device)
    won = torch.zeros(n, dtype=torch.bool, device=device)
    truncated = torch.zeros(n, dtype=torch.bool, device=device)
    active = torch.ones(n, dtype=torch.bool, device=device)
    survived = None
    task = getattr(env, "task", None)
    read_survival = bool(getattr(task, "noop_means_dead", False))
    has_win = has_truncation = None  # known from the first step's keys
    steps: dict[str, list] = {}
    td: TensorDictBase = env.reset()
    attacked_policy = None  # whether the policy writes attack entries, known after its first call
    scheduled = None  # a timed attack's attacked steps per battle
    records = {key: [] for key in record}
    while True:
        td = policy(td)
        for key, seen in records.items():  # zero once a battle has ended
            value = td.get(key)
            seen.append((value * active.reshape(n, *([1] * (value.ndim - 1))).to(value.dtype)).cpu())
        if attacked_policy is None:
            keys = set(td.keys(True))
            attacked_policy = ("attack", "attacked") in keys
            optional = [k for k in OPTIONAL_ATTACK_METRICS if ("attack", k) in keys]
            if ("attack", "scheduled") in keys:
                scheduled = torch.zeros(n, dtype=torch.long, device=device)
        if scheduled is not None:
            scheduled += td.get(("attack", "scheduled")).reshape(n) & active
        if attacked_policy:
            # record the attack's per-step measures, for battles still running
            attacked = td.get(("attack", "attacked")).reshape(n) & active
            rows = attacked.nonzero().squeeze(1)
            steps.setdefault("battle", []).append(rows.cpu())
            for k in ATTACK_METRICS[1:]:
                steps.setdefault(k, []).append(td.get(("attack", k)).reshape(n)[rows].cpu())
            for k in optional:
                steps.setdefault(k, []).append(td.get(("attack", k)).reshape(n)[rows].cpu())
        td = env.step(td)
        nxt = td.get("next")
        returns += nxt.get("reward").reshape(n) * active
        lengths += active
        done = nxt.get("done").reshape(n)
        ending = active & done
        if has_win is None:
            has_win, has_truncation = "battle_won" in nxt.keys(), "truncated" in nxt.keys()
        if has_win:
            won |= ending & nxt.get("battle_won").reshape(n)
        mask = nxt.get(("agents", "action_mask"), None) if read_survival else None
        if mask is not None:  # an agent is alive while no-op (action 0) is illegal for it
            alive = ~mask[..., 0].reshape(n, -1)
            # frozen at the battle's last step; later steps belong to no battle of ours
            survived = alive if survived is None else torch.where(active[:, None], alive, survived)
        if has_truncation:
            truncated |= ending & nxt.get("truncated").reshape(n)
        active &= ~done
        if not active.any():
            break
        td = step_mdp(td)
    out = {"returns": returns.cpu(), "won": won.cpu() if has_win else None, "lengths": lengths.cpu(),
           "truncated": truncated.cpu() if has_truncation else None,
           "attack": {k: torch.cat(v) for k, v in steps.items()},
           "records": {k: torch.stack(v, dim=1) for k, v in records.items()}}
    if survived is not None:
        out["survived"] = survived.cpu()
    if scheduled is not None:
        out["scheduled"] = scheduled.cpu()
    return out
