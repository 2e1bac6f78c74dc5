"""A learned adversary for a continuous-action team: TD3 (TorchRL's ``TD3Loss``) on the victim's action.

The paper's OW, with continuous actions: a deterministic policy that reads the victim's observation and
the state and outputs the victim's action (in the team's action box) so as to minimise the team reward,
the rest of the team frozen and acting as trained. Trained off-policy with TorchRL's ``TD3Loss`` (twin
critics, target smoothing, a delayed actor), ``SoftUpdate`` and a ``TensorDictReplayBuffer``, on the
battles of the ``train`` seed stream. Its action is the "learned" target of
:func:`~torchrl_marl_attack.attacks.continuous.evaluate_continuous_attack` (``direct=True``: its direct
control; with a crafter: the observation attack that lures the victim into it).

    >>> import torch, tempfile, os
    >>> from tensordict.nn import TensorDictModule, NormalParamExtractor
    >>> from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
    >>> from torchrl_marl_attack.teams import ContinuousTeam
    >>> task = {"name": "vmas:navigation", "max_steps": 5, "kwargs": {"n_agents": 2, "continuous_actions": True}}
    >>> net = TensorDictModule(torch.nn.Sequential(MultiAgentMLP(18, 4, n_agents=2, centralised=False,
    ...     share_params=True, depth=1, num_cells=8), NormalParamExtractor()), in_keys=[("agents", "observation")],
    ...     out_keys=[("agents", "loc"), ("agents", "scale")])
    >>> team = ContinuousTeam(ProbabilisticActor(net, in_keys=[("agents", "loc"), ("agents", "scale")],
    ...     out_keys=[("agents", "action")], distribution_class=TanhNormal), task=task)
    >>> path = os.path.join(tempfile.mkdtemp(), "adv.safetensors")
    >>> adv = train_continuous_adversary(team, total_steps=400, num_envs=8, warmup=80, output=path, progress=False)
    >>> load_continuous_adversary(path).metadata["victim"]
    0
"""

from __future__ import annotations

import json
import math

import torch
from tensordict import TensorDict
from torch import nn

from torchrl_marl_attack.attacks.continuous import (FORMAT, ContinuousAdversary, _actor_net,
                                                    load_continuous_adversary)

__all__ = ["ContinuousAdversary", "train_continuous_adversary", "load_continuous_adversary", "FORMAT"]

OBS_KEY = "adversary_observation"


class _Q(nn.Module):
    def __init__(self, n_in: int, dim: int, hidden: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(n_in + dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                 nn.Linear(hidden, 1))

    def forward(self, obs, action):
        return self.net(torch.cat([obs, action], -1))


def train_continuous_adversary(team, *, victim: int = 0, total_steps: int = 200_000, num_envs: int = 32,
                               seed: int = 0, hidden: int = 128, lr: float = 3e-4, batch_size: int = 256,
                               buffer_size: int = 200_000, warmup: int = 5_000, exploration: float = 0.2,
                               gamma: float = 0.99, tau: float = 0.005, output: str | None = None,
                               progress: bool = True, device="cpu") -> ContinuousAdversary:
    """TD3 against ``team`` (a :class:`~torchrl_marl_attack.teams.ContinuousTeam`) for ``victim`` (see the module
    docstring); ``total_steps`` env steps (summed over the ``num_envs`` battles), one gradient step per batch
    of env steps after ``warmup`` uniform-random ones; written to ``output`` (safetensors, atomically)."""
    from torchrl.data import Bounded, LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.modules import Actor, ValueOperator
    from torchrl.objectives import SoftUpdate, TD3Loss

    from torchrl_marl_attack.pretrained import env_for_team

    if not getattr(team, "continuous", False):
        raise ValueError("train_continuous_adversary trains against a continuous-action team (ContinuousTeam); a "
                         "discrete team's adversary is train_adversary's OW / OWR")
    for name, value in (("total_steps", total_steps), ("num_envs", num_envs), ("batch_size", batch_size)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    env = team.wrap_env(env_for_team(team.metadata, num_envs=num_envs, device=device, seed=seed, stream="train"))
    team.to(device).check_env(env)
    if not 0 <= victim < team.n_agents:
        raise ValueError(f"victim={victim} is not an agent of the team (0..{team.n_agents - 1})")
    low, high, dim = team.low, team.high, team.action_dim
    policy = team.policy()
    td = env.reset()
    n_in = td.get(team.obs_key).shape[-1] + td.get("state").shape[-1]
    torch.manual_seed(seed)
    spec = Bounded(low=low, high=high, shape=(dim,), device=device)
    actor = Actor(_actor_net(n_in, dim, hidden, low, high), in_keys=[OBS_KEY], out_keys=["action"], spec=spec)
    qvalue = ValueOperator(_Q(n_in, dim, hidden), in_keys=[OBS_KEY, "action"])
    loss = TD3Loss(actor, qvalue, action_spec=spec, policy_noise=0.2 * float((high - low).max()) / 2,
                   noise_clip=0.5 * float((high - low).max()) / 2)
    loss.make_value_estimator(gamma=gamma)
    updater = SoftUpdate(loss, tau=tau)
    optim_actor = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=lr)
    optim_q = torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=lr)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(buffer_size, device=device), batch_size=batch_size)
    gen = torch.Generator().manual_seed(seed)
    adversary = ContinuousAdversary(actor.module, {"victim": victim})
    steps, updates, returns, running = 0, 0, torch.zeros(num_envs, device=device), []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total_steps, desc=f"continuous adversary, victim {victim}", unit="step")
    while steps < total_steps:
        with torch.no_grad():
            actions = policy(td.clone(False)).get(team.action_key).clone()
            obs = adversary.inputs(td, team.obs_key)
            if steps < warmup:
                a = low + torch.rand(num_envs, dim, generator=gen).to(device) * (high - low)
            else:
                noise = torch.randn(num_envs, dim, generator=gen).to(device) * exploration * (high - low) / 2
                a = torch.max(torch.min(actor.module(obs) + noise, high), low)
        actions[:, victim] = a
        td.set(team.action_key, actions)
        td, next_td = env.step_and_maybe_reset(td)
        reward = -td.get(("next", "reward"))  # the adversary's reward: the team's, negated
        done = td.get(("next", "done"))
        terminated = td.get(("next", "terminated"), done)
        next_obs = adversary.inputs(td.get("next"), team.obs_key)
        buffer.extend(TensorDict({OBS_KEY: obs, "action": a,
                                  "next": {OBS_KEY: next_obs, "reward": reward, "done": done,
                                           "terminated": terminated}}, [num_envs], device=device))
        returns += td.get(("next", "reward")).reshape(-1)
        finished = done.reshape(-1)
        if finished.any():
            running += returns[finished].tolist()
            returns[finished] = 0
        td = next_td
        steps += num_envs
        if steps >= warmup:
            sample = buffer.sample()
            out = loss(sample)
            optim_q.zero_grad()
            out["loss_qvalue"].backward()
            optim_q.step()
            if updates % 2 == 0:  # TD3's delayed actor
                optim_actor.zero_grad()
                loss(sample)["loss_actor"].backward()
                optim_actor.step()
                updater.step()
            updates += 1
        if bar is not None:
            bar.update(num_envs)
            if running:
                bar.set_postfix(team_return=f"{sum(running[-64:]) / len(running[-64:]):.2f}")
    if bar is not None:
        bar.close()
    metadata = {"format": FORMAT, "victim": victim, "n_in": n_in, "dim": dim, "hidden": hidden,
                "low": low.tolist(), "high": high.tolist(), "team": team.label, "task": team.metadata,
                "total_steps": steps, "seed": seed, "stream": "train",
                "team_return_last_episodes": (sum(running[-64:]) / len(running[-64:])) if running else math.nan}
    adversary = ContinuousAdversary(actor.module.to("cpu").eval(), metadata)
    if output is not None:
        from safetensors.torch import save_file

        from torchrl_marl_attack.utils import atomic_write

        tensors = {k: v.detach().contiguous() for k, v in adversary.net.state_dict().items()}
        atomic_write(output, lambda tmp: save_file(tensors, tmp, metadata={"adversary": json.dumps(metadata)}))
    return adversary


def main(argv=None) -> int:
    """``python -m torchrl_marl_attack.training.continuous_adversary --team CARD --out FILE``: train one."""
    import argparse

    from torchrl_marl_attack.teams import team_source

    parser = argparse.ArgumentParser(description="TD3 adversary (victim's action) against a continuous-action team")
    parser.add_argument("--team", required=True, help="the team: a team card (team.yaml) of a continuous-action task")
    parser.add_argument("--out", required=True)
    parser.add_argument("--victim", type=int, default=0)
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    team = team_source(args.team).load()
    adversary = train_continuous_adversary(team, victim=args.victim, total_steps=args.steps, seed=args.seed,
                                           output=args.out)
    print(f"wrote {args.out}; team return over its last training episodes "
          f"{adversary.metadata['team_return_last_episodes']:.3f}")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
