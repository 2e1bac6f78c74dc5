"""The victim's preference gap on clean battles: where the strategically-timed rule's threshold comes from.

    python tools/victim_gaps.py                       # shipped team, victim 0, 64 battles of the eval stream
    python tools/victim_gaps.py --team outputs/train_team/2s3z_seed2/best.safetensors --victim 1

Prints quantiles of max - min of the victim's clean Q-values over its legal actions, over the steps
where it has a choice (``attacks.timing``'s ``gap`` rule attacks from ``threshold`` up). The eval
stream: never the report's battles.
"""

from __future__ import annotations

import argparse

import torch
from torchrl.envs.utils import step_mdp

from torchrl_marl_attack.attacks.timing import preference_gap
from torchrl_marl_attack.modules import make_team_policy, team_env
from torchrl_marl_attack.pretrained import env_for_team, load_team, read_metadata, resolve_team_path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--team", default="pretrained:qmix_2s3z")
    parser.add_argument("--victim", type=int, default=0)
    parser.add_argument("--battles", type=int, default=64)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    path = resolve_team_path(args.team)
    env = env_for_team(read_metadata(path), num_envs=args.battles, seed=args.seed, stream="eval")
    team = load_team(path, env=env)
    if not 0 <= args.victim < env.n_agents:
        raise SystemExit(f"--victim {args.victim} is outside the team of {env.n_agents} agents")
    play, policy = team_env(env, team.qnet), make_team_policy(team.qnet)
    td, gaps = play.reset(), []
    alive = torch.ones(args.battles, dtype=torch.bool)
    with torch.no_grad():
        while alive.any():
            td = policy(td)
            q, mask = td["agents", "action_value"][:, args.victim], td["agents", "action_mask"][:, args.victim]
            choice = (mask.sum(-1) > 1) & alive
            gaps.append(preference_gap(q, mask)[choice])
            td = play.step(td)
            alive &= ~td["next", "done"].reshape(-1)
            td = step_mdp(td)
    g = torch.cat(gaps).double()
    qs = (0.1, 0.25, 0.5, 0.75, 0.9)
    print(f"{args.team}, victim {args.victim}: {g.numel()} steps with a choice in {args.battles} clean battles "
          f"(seed {args.seed}, eval stream)")
    print("gap quantiles: " + ", ".join(f"{int(100 * p)}%: {float(g.quantile(p)):.3f}" for p in qs))


if __name__ == "__main__":
    main()
