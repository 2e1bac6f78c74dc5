"""The docs page of the TorchRL example teams: their robustness reports, checked against their own loop.

    python examples/torchrl_teams.py train vdn --frames 1500000 --out runs/examples/vdn    # (and ippo, gru)
    PYTHONPATH=. python recipes/robustness.py team=runs/examples/vdn/team.yaml output_dir=runs/robustness/vdn episodes=200
    PYTHONPATH=. python recipes/train_adversary.py team=runs/examples/vdn/team.yaml lambda_=0.02 use_state=true \\
        total_steps=300000 eval.interval=50000 eval.episodes=128 output_dir=runs/adversary/vdn_owr
    PYTHONPATH=. python examples/torchrl_teams_report.py --runs runs --out docs/results/torchrl-teams.md

For each team found under ``--runs`` (``examples/<kind>/team.yaml``, ``robustness/<kind>/results.json`` and, where
trained, ``adversary/<kind>_owr/best.safetensors``) it writes one row: the clean return of the report, the
same battles replayed by the team's own loop (TorchRL's ``VmasEnv`` on the report's seed, ``env.rollout``
with the module as it is) and whether the two are equal, the random-victim and LW direct-control cells,
d-JSMA toward LW (target reached, L1, return) and the reduction below the random victim; with an OWR, its
direct-control and d-JSMA + OWR cells on the same battles.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from torchrl_marl_attack.attacks import AttackSpec
from torchrl_marl_attack.envs.tasks import _battle_seed
from torchrl_marl_attack.evaluation.stats import mean_ci
from torchrl_marl_attack.experiments import evaluate_attack
from torchrl_marl_attack.teams import team_source
from torchrl_marl_attack.utils import atomic_write


def cell(results: dict, path: str) -> dict | None:
    for c in results["cells"]:
        if c["path"] == path:
            return c["summary"]
    return None


def own_loop_return(card: str, episodes: int, seed: int, stream: str) -> float:
    """The team's own loop on the report's battles: VmasEnv seeded as the report's env, env.rollout, the team
    reward (the agents' mean) summed up to each episode's first end, averaged."""
    from torchrl.envs import TransformedEnv, VmasEnv
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    source = team_source(card)
    task = source.metadata["task"]
    team = source.load()
    scenario = task["name"].split(":", 1)[1]
    env = VmasEnv(scenario, num_envs=episodes, continuous_actions=False, categorical_actions=True,
                  max_steps=task["max_steps"], seed=_battle_seed(seed, stream), **task["kwargs"])
    team.check_env(env)
    env = TransformedEnv(env, team.env_transforms()[0])
    for t in team.env_transforms()[1:]:
        env.append_transform(t)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = env.rollout(task["max_steps"], team.module, break_when_any_done=False)
    reward = td["next", "agents", "reward"].mean(-2).squeeze(-1)  # [episodes, T]
    done = td["next", "done"].squeeze(-1).long()
    first = ((done.cumsum(-1) - done) == 0).to(reward.dtype)  # the steps up to and with each episode's first end
    returns = torch.zeros(reward.shape[0], dtype=reward.dtype)
    for t in range(reward.shape[1]):  # summed step by step, in the reward's dtype, as the evaluation sums them
        returns += reward[:, t] * first[:, t]
    return mean_ci(returns)[0]


def _lambda(path) -> float:
    from torchrl_marl_attack.pretrained import read_adversary_metadata

    return float(read_adversary_metadata(path)["lambda"])


def row(kind: str, runs: Path) -> dict | None:
    card = runs / "examples" / kind / "team.yaml"
    results_file = runs / "robustness" / kind / "results.json"
    if not card.exists() or not results_file.exists():
        return None
    results = json.loads(results_file.read_text())
    seed = results["meta"]["seeds"][0]
    clean = cell(results, "direct/policy=none/v0-s0")
    random_victim = cell(results, "direct/policy=random/v0-s0")
    lw = cell(results, "direct/policy=lw/v0-s0")
    djsma_lw = cell(results, "djsma/target=lw/v0-s0")
    djsma_random = cell(results, "djsma/target=random/v0-s0")
    own = own_loop_return(str(card), clean["episodes"], seed["seed"], seed["stream"])
    out = {"kind": kind, "label": team_source(str(card)).label, "episodes": clean["episodes"],
           "seed": seed["seed"], "stream": seed["stream"], "clean": clean["mean_return"], "own_loop": own,
           "random_victim": random_victim["mean_return"], "lw_direct": lw["mean_return"],
           "djsma_lw": djsma_lw["mean_return"], "djsma_lw_success": djsma_lw["target_success_rate"],
           "djsma_lw_l1": djsma_lw["mean_l1"], "djsma_random_success": djsma_random["target_success_rate"]}
    candidates = sorted(str(p) for d in (runs / "adversary").glob(f"{kind}_owr*") if d.is_dir()
                        for p in (d / "best.safetensors", d / "final.safetensors") if p.exists())
    if candidates:  # chosen by a command, on the select stream (never the report's battles)
        from torchrl_marl_attack.selection import score_candidates

        selection = score_candidates(candidates, "adversary", episodes=200)
        adversary = selection.scores[0].path
        out.update(owr=str(Path(adversary).relative_to(runs)), owr_candidates=len(candidates),
                   owr_lambda=json.loads(json.dumps(_lambda(adversary))))
        common = dict(episodes=clean["episodes"], seed=seed["seed"], stream=seed["stream"])
        direct = evaluate_attack(AttackSpec("direct", target="owr", adversary=str(adversary)), str(card), **common)
        lured = evaluate_attack(AttackSpec("perturb", target="owr", adversary=str(adversary), crafter="djsma",
                                           crafter_options={"thetas": [0.1, 0.5, 1.0, 2.0]}), str(card), **common)
        out.update(owr_direct=direct["mean_return"], djsma_owr=lured["mean_return"],
                   djsma_owr_success=lured["target_success_rate"], djsma_owr_l1=lured["mean_l1"])
    return out


def render(rows: list[dict], command: str) -> str:
    lines = ["# Teams trained by TorchRL's own pieces, attacked", "",
             "Three teams trained on VMAS `navigation` (3 agents, discrete actions, 100 steps) by "
             "`examples/torchrl_teams.py`, which imports nothing of this project: a VDN team (`MultiAgentMLP` + "
             "`QValueModule`, `QMixerLoss` with `VDNMixer`), an IPPO team (`ProbabilisticActor` over categorical "
             "logits, `ClipPPOLoss`) and a recurrent team (TorchRL's `GRUModule`, PPO). Each is measured by "
             "`recipes/robustness.py team=<its team.yaml>` (victim agent 0; returns are the team reward, the mean "
             "of the agents' rewards, summed over the episode).", "",
             f"Generated by `{command}`; every cell's episodes are seed {rows[0]['seed']} of the "
             f"`{rows[0]['stream']}` stream ({rows[0]['episodes']} episodes per cell)." if rows else "No runs found.", "",
             "| team | clean | own loop (equal?) | random victim | LW, direct | d-JSMA+LW: target reached | L1 | return "
             "| below random victim | OWR, direct | d-JSMA+OWR: target reached | return | OWR checkpoint |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        owr = (f"{r['owr_direct']:.2f} | {r['djsma_owr_success']:.1%} | {r['djsma_owr']:.2f} | "
               f"`{r['owr']}` (lambda {r['owr_lambda']:g}, best of {r['owr_candidates']})"
               if "owr_direct" in r else "- | - | - | -")
        lines.append(f"| {r['label']} | {r['clean']:.2f} | {r['own_loop']:.2f} ({'yes' if r['own_loop'] == r['clean'] else 'NO'}) "
                     f"| {r['random_victim']:.2f} | {r['lw_direct']:.2f} | {r['djsma_lw_success']:.1%} | "
                     f"{r['djsma_lw_l1']:.2f} | {r['djsma_lw']:.2f} | {r['random_victim'] - r['djsma_lw']:.2f} | {owr} |")
    usage = __doc__.split("\n\n")[1]  # the commands of this module's docstring: the whole pipeline
    lines += ["", "The pipeline, from a checkout (`runs/` is any folder; the teams take 6-8 min each on one CPU "
              "thread, a report 2-4 min, an adversary 3-5 min):", "", "```bash", *[l[4:] for l in usage.splitlines()],
              "```", "", "`own loop`: the same episodes played by TorchRL's `VmasEnv` seeded as the report's env and "
              "`env.rollout` with the team's module as it is (`ExplorationType.DETERMINISTIC`); `equal?` compares "
              "the two means exactly. The OWR adversaries (observation and state) were trained by "
              "`recipes/train_adversary.py team=<team.yaml> lambda_=... use_state=true total_steps=300000`; each "
              "team's is chosen among the best and final checkpoints of its runs by `score_candidates` (the "
              "`select_checkpoint` recipe's function) on 200 episodes of the `select` stream; its cells play the "
              "report's battles. For the policy-based teams (IPPO, GRU), whose scores are logits, runs of lambda 0.02 "
              "(the 2s3z adversaries' setting) and 0.001 were both candidates: OWR's regulariser is the squared "
              "score gap, which is on a larger scale for logits than for Q-values. Each team's full report (every victim, the FGSM / it-FGSM sweeps, the L1 budget curve) "
              "is its `REPORT.md`.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--kinds", nargs="+", default=["vdn", "ippo", "gru"])
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    rows = [r for r in (row(k, args.runs) for k in args.kinds) if r is not None]
    command = "python examples/torchrl_teams_report.py " + " ".join(sys.argv[1:] if argv is None else argv)
    text = render(rows, command)
    atomic_write(args.out, lambda tmp: Path(tmp).write_text(text))
    json_path = args.out.with_suffix(".json")
    atomic_write(json_path, lambda tmp: Path(tmp).write_text(json.dumps(rows, indent=2)))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
