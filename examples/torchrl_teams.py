"""Train three small multi-agent teams on VMAS ``navigation`` with plain TorchRL.

This script only uses torch, torchrl, tensordict, vmas and yaml. It trains

* ``vdn``  -- a value-based team: a shared per-agent Q-network (``MultiAgentMLP``
  + ``QValueModule``) trained with ``QMixerLoss`` and a ``VDNMixer``
  (as in TorchRL's ``sota-implementations/multiagent/qmix_vdn.py``);
* ``ippo`` -- a policy-based team: a shared categorical ``ProbabilisticActor``
  trained with ``ClipPPOLoss`` + ``GAE`` and a per-agent critic
  (as in ``sota-implementations/multiagent/mappo_ippo.py``, with discrete actions);
* ``mappo`` -- a continuous-action team: a ``TanhNormal`` ``ProbabilisticActor`` (2-d force in
  [-1, 1] per agent) trained with ``ClipPPOLoss`` and a centralised critic, VMAS's native
  form (``mappo_ippo.py`` as TorchRL ships it, continuous actions);
* ``gru``  -- a recurrent policy-based team: embedding MLP -> ``GRUModule`` (run per
  agent by the small ``AgentGRU`` wrapper below) -> logits MLP, trained with PPO.
  Each sample's log-probability is recomputed from the hidden state stored in
  the collected batch (step mode, no back-propagation through time).

Each team is saved as a plain state dict (``policy.pt``) next to a ``team.yaml``
that names the factory to rebuild the module, so it can be loaded with::

    policy = vdn_policy()
    policy.load_state_dict(torch.load("policy.pt", weights_only=True))

Usage (from the repository root, so that ``examples.torchrl_teams`` is importable
by whoever loads a ``team.yaml``)::

    python examples/torchrl_teams.py train vdn  --frames 1500000 --out runs/vdn
    python examples/torchrl_teams.py train ippo --frames 1500000 --out runs/ippo
    python examples/torchrl_teams.py train gru  --frames 1200000 --out runs/gru

Each takes about 5-7 minutes on one CPU thread (the ``gru`` team is the slowest
per frame). ``--seed`` (default 0) seeds the networks and the training envs.

After training, the script prints the greedy (``ExplorationType.DETERMINISTIC``)
mean team return of the trained module and of the untrained factory module over
64 episodes of a fresh environment seeded with 12345.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import torch
import yaml
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import Composite, LazyTensorStorage, TensorDictReplayBuffer, Unbounded
from torchrl.data.replay_buffers.samplers import RandomSampler, SamplerWithoutReplacement
from torchrl.envs import InitTracker, RewardSum, TensorDictPrimer, TransformedEnv, VmasEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import (
    MLP,
    EGreedyModule,
    GRUModule,
    MultiAgentMLP,
    ProbabilisticActor,
    QValueModule,
    TanhNormal,
    ValueOperator,
    VDNMixer,
)
from tensordict.nn import NormalParamExtractor
from torchrl.objectives import ClipPPOLoss, QMixerLoss, SoftUpdate, ValueEstimators

N_AGENTS = 3
OBS = 18
ACTIONS = 9
CONTINUOUS_DIM = 2  # VMAS navigation's continuous action: a 2-d force
MAX_STEPS = 100
HIDDEN = 64  # width of every network, and the GRU's hidden size
TASK = {"name": "vmas:navigation", "max_steps": MAX_STEPS, "kwargs": {"n_agents": N_AGENTS}}
CONTINUOUS_TASK = {"name": "vmas:navigation", "max_steps": MAX_STEPS,
                   "kwargs": {"n_agents": N_AGENTS, "continuous_actions": True}}

EVAL_EPISODES = 64
EVAL_SEED = 12345


# --------------------------------------------------------------------------- env


def make_env(num_envs: int, seed: int, recurrent: bool = False, continuous: bool = False) -> TransformedEnv:
    """VMAS navigation with 3 agents and categorical actions (``continuous=True``: 2-d forces).

    ``recurrent=True`` adds what the GRU policy needs: an ``is_init`` flag and a
    zero-initialised per-agent hidden state ``("agents", "rs")`` of shape
    ``[num_layers=1, HIDDEN]``, reset together with the environment.
    """
    env = VmasEnv(
        "navigation",
        num_envs=num_envs,
        continuous_actions=continuous,
        categorical_actions=not continuous,
        max_steps=MAX_STEPS,
        seed=seed,
        n_agents=N_AGENTS,
    )
    env = TransformedEnv(
        env, RewardSum(in_keys=[("agents", "reward")], out_keys=[("agents", "episode_reward")])
    )
    if recurrent:
        env.append_transform(InitTracker())
        env.append_transform(
            TensorDictPrimer(
                Composite(
                    agents=Composite(rs=Unbounded(shape=(N_AGENTS, 1, HIDDEN)), shape=(N_AGENTS,))
                ),
                reset_key="_reset",
                expand_specs=True,
            )
        )
    return env


# --------------------------------------------------------------------- factories


def _agent_mlp(n_out: int, num_cells: int = HIDDEN) -> MultiAgentMLP:
    """A decentralised MLP shared by the agents: [*, N_AGENTS, OBS] -> [*, N_AGENTS, n_out]."""
    return MultiAgentMLP(
        n_agent_inputs=OBS,
        n_agent_outputs=n_out,
        n_agents=N_AGENTS,
        centralised=False,
        share_params=True,
        depth=2,
        num_cells=num_cells,
        activation_class=torch.nn.Tanh,
    )


def _categorical_actor(module: TensorDictModuleBase) -> ProbabilisticActor:
    """Sample ``("agents", "action")`` from the ``("agents", "logits")`` that ``module`` writes."""
    return ProbabilisticActor(
        module=module,
        in_keys=[("agents", "logits")],
        out_keys=[("agents", "action")],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
    )


def vdn_policy(seed: int = 0, num_cells: int = HIDDEN) -> TensorDictSequential:
    """Greedy per-agent Q-network: writes action values and the argmax action."""
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        q_net = TensorDictModule(
            _agent_mlp(ACTIONS, num_cells),
            in_keys=[("agents", "observation")],
            out_keys=[("agents", "action_value")],
        )
    return TensorDictSequential(
        q_net,
        QValueModule(
            action_space="categorical",
            action_value_key=("agents", "action_value"),
            out_keys=[
                ("agents", "action"),
                ("agents", "action_value"),
                ("agents", "chosen_action_value"),
            ],
        ),
    )


def ippo_policy(seed: int = 0, num_cells: int = HIDDEN) -> ProbabilisticActor:
    """Categorical per-agent actor with shared parameters."""
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        logits = TensorDictModule(
            _agent_mlp(ACTIONS, num_cells),
            in_keys=[("agents", "observation")],
            out_keys=[("agents", "logits")],
        )
    return _categorical_actor(logits)


def mappo_policy(seed: int = 0, num_cells: int = HIDDEN) -> ProbabilisticActor:
    """Continuous per-agent actor with shared parameters: ``TanhNormal`` over a 2-d force in [-1, 1]."""
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        params = TensorDictModule(
            torch.nn.Sequential(_agent_mlp(2 * CONTINUOUS_DIM, num_cells), NormalParamExtractor()),
            in_keys=[("agents", "observation")],
            out_keys=[("agents", "loc"), ("agents", "scale")],
        )
    return ProbabilisticActor(
        module=params,
        in_keys=[("agents", "loc"), ("agents", "scale")],
        out_keys=[("agents", "action")],
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
        return_log_prob=True,
    )


def is_continuous(policy: torch.nn.Module) -> bool:
    return any(getattr(m, "distribution_class", None) is TanhNormal for m in policy.modules())


class AgentGRU(TensorDictModuleBase):
    """Run a ``GRUModule`` once per agent, on the ``"agents"`` sub-tensordict.

    ``GRUModule`` reads its inputs, hidden state and ``is_init`` flag from one
    tensordict. In VMAS the features and hidden state live under ``"agents"``
    (shape ``[*B, N_AGENTS]``) while ``is_init`` lives at the root (``[*B, 1]``),
    so this wrapper gathers them into a ``[*B, N_AGENTS]`` tensordict, runs the
    GRU in step mode, and writes back ``("agents", "features")`` and the next
    hidden state ``("next", "agents", "rs")``.
    """

    def __init__(self, input_size: int, hidden_size: int):
        super().__init__()
        self.gru = GRUModule(
            input_size=input_size,
            hidden_size=hidden_size,
            in_keys=["embed", "rs"],
            out_keys=["features", ("next", "rs")],
        )
        self.in_keys = [("agents", "embed"), ("agents", "rs"), "is_init"]
        self.out_keys = [("agents", "features"), ("next", "agents", "rs")]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        agents = tensordict.get("agents")
        is_init = tensordict.get("is_init")  # [*B, 1]
        is_init = is_init.unsqueeze(-2).expand(*agents.batch_size, 1)  # [*B, N_AGENTS, 1]
        inputs = TensorDict(
            {"embed": agents.get("embed"), "rs": agents.get("rs"), "is_init": is_init},
            batch_size=agents.batch_size,
        )
        outputs = self.gru(inputs)
        tensordict.set(("agents", "features"), outputs.get("features"))
        tensordict.set(("next", "agents", "rs"), outputs.get(("next", "rs")))
        return tensordict


def gru_policy(seed: int = 0) -> ProbabilisticActor:
    """Recurrent categorical actor: obs -> embed -> GRU (per agent) -> logits.

    Needs an env built with ``make_env(..., recurrent=True)`` (``InitTracker`` and
    a ``TensorDictPrimer`` for ``("agents", "rs")`` of size ``HIDDEN``).
    """
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        net = TensorDictSequential(
            TensorDictModule(
                MLP(in_features=OBS, out_features=HIDDEN, num_cells=[]),
                in_keys=[("agents", "observation")],
                out_keys=[("agents", "embed")],
            ),
            AgentGRU(input_size=HIDDEN, hidden_size=HIDDEN),
            TensorDictModule(
                MLP(in_features=HIDDEN, out_features=ACTIONS, num_cells=[HIDDEN]),
                in_keys=[("agents", "features")],
                out_keys=[("agents", "logits")],
            ),
        )
    return _categorical_actor(net)


FACTORIES = {"vdn": vdn_policy, "ippo": ippo_policy, "gru": gru_policy, "mappo": mappo_policy}


def is_recurrent(policy: torch.nn.Module) -> bool:
    return any(isinstance(m, AgentGRU) for m in policy.modules())


# -------------------------------------------------------------------- evaluation


@torch.no_grad()
def evaluate(
    policy: TensorDictModuleBase, episodes: int = EVAL_EPISODES, seed: int = EVAL_SEED
) -> float:
    """Greedy mean team return over ``episodes`` episodes of a fresh env.

    The team reward of a step is the mean over agents of the per-agent reward;
    an episode's return sums it up to (and including) the first ``done``.
    """
    env = make_env(episodes, seed, recurrent=is_recurrent(policy), continuous=is_continuous(policy))
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(MAX_STEPS, policy, break_when_any_done=False)
    env.close()
    team_reward = rollout.get(("next", "agents", "reward")).mean(-2).squeeze(-1)  # [episodes, T]
    done = rollout.get(("next", "done")).squeeze(-1).long()  # [episodes, T]
    before_first_done = (done.cumsum(-1) - done) == 0  # steps up to and including the first done
    return (team_reward * before_first_done).sum(-1).mean().item()


def _episode_reward(batch: TensorDictBase) -> float:
    """Mean team return of the episodes that ended in a collected batch."""
    done = batch.get(("next", "done")).squeeze(-1)
    returns = batch.get(("next", "agents", "episode_reward")).mean(-2).squeeze(-1)
    return returns[done].mean().item() if done.any() else float("nan")


def _log(frames: int, total: int, start: float, batch: TensorDictBase, **extra: float) -> None:
    """Print progress every 10 batches (and for the last one)."""
    if (frames // batch.numel()) % 10 and frames < total:
        return
    info = " ".join(f"{k}={v:.3f}" for k, v in extra.items())
    print(
        f"frames {frames:>8d}/{total}  {time.time() - start:6.0f}s  "
        f"episode_reward {_episode_reward(batch):7.3f}  {info}",
        flush=True,
    )


# ---------------------------------------------------------------------- training


def train_vdn(frames: int, seed: int = 0, num_envs: int = 60) -> TensorDictSequential:
    """VDN: QMixerLoss with a VDNMixer, TD(0) targets, soft target updates."""
    env = make_env(num_envs, seed)
    policy = vdn_policy(seed=seed)
    action_spec = env.full_action_spec_unbatched
    explore = TensorDictSequential(
        policy,
        EGreedyModule(
            spec=action_spec,
            action_key=("agents", "action"),
            eps_init=1.0,
            eps_end=0.05,
            annealing_num_steps=frames // 2,
        ),
    )
    frames_per_batch = num_envs * MAX_STEPS
    collector = Collector(
        env,
        explore,
        frames_per_batch=frames_per_batch,
        total_frames=frames,
        auto_register_policy_transforms=False,  # make_env builds what the policies need
    )
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(100_000), sampler=RandomSampler(), batch_size=1024
    )
    mixer = TensorDictModule(
        VDNMixer(n_agents=N_AGENTS, device="cpu"),
        in_keys=[("agents", "chosen_action_value")],
        out_keys=["chosen_action_value"],
    )
    loss_module = QMixerLoss(policy, mixer, delay_value=True, action_space="categorical")
    loss_module.set_keys(
        action_value=("agents", "action_value"),
        local_value=("agents", "chosen_action_value"),
        global_value="chosen_action_value",
        action=("agents", "action"),
    )
    loss_module.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    target_updater = SoftUpdate(loss_module, eps=0.995)
    optim = torch.optim.Adam(loss_module.parameters(), lr=5e-4)

    start, total = time.time(), 0
    for batch in collector:
        # VDN optimises one team reward: average the per-agent rewards.
        batch.set(("next", "reward"), batch.get(("next", "agents", "reward")).mean(-2))
        total += batch.numel()
        buffer.extend(batch.reshape(-1))
        for _ in range(30):  # gradient steps per collected batch
            loss = loss_module(buffer.sample())["loss"]
            loss.backward()
            torch.nn.utils.clip_grad_norm_(loss_module.parameters(), 10.0)
            optim.step()
            optim.zero_grad()
            target_updater.step()
        explore[1].step(frames=batch.numel())
        collector.update_policy_weights_()
        _log(total, frames, start, batch, loss=loss.item(), eps=explore[1].eps.item())
    collector.shutdown()
    return policy


def train_ppo(
    policy: ProbabilisticActor, frames: int, seed: int = 0, num_envs: int = 60, epochs: int = 4
) -> ProbabilisticActor:
    """Independent PPO with a per-agent (decentralised, shared) critic.

    Works for the feed-forward and the recurrent actor alike: the collected
    batch holds each step's hidden state ``("agents", "rs")`` and ``is_init``,
    so the loss recomputes each sample's log-probability in step mode and the
    minibatches can be shuffled freely.
    """
    continuous = is_continuous(policy)
    env = make_env(num_envs, seed, recurrent=is_recurrent(policy), continuous=continuous)
    critic_net = _agent_mlp(1)
    if continuous:  # MAPPO: the critic reads every agent's observation
        critic_net = MultiAgentMLP(n_agent_inputs=OBS, n_agent_outputs=1, n_agents=N_AGENTS, centralised=True,
                                   share_params=True, depth=2, num_cells=HIDDEN, activation_class=torch.nn.Tanh)
    critic = ValueOperator(
        critic_net,
        in_keys=[("agents", "observation")],
        out_keys=[("agents", "state_value")],
    )
    frames_per_batch = num_envs * MAX_STEPS
    collector = Collector(
        env,
        policy,
        frames_per_batch=frames_per_batch,
        total_frames=frames,
        auto_register_policy_transforms=False,  # make_env builds what the policies need
    )
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(frames_per_batch),
        sampler=SamplerWithoutReplacement(),
        batch_size=frames_per_batch // 6,
    )
    loss_module = ClipPPOLoss(
        actor_network=policy,
        critic_network=critic,
        clip_epsilon=0.2,
        entropy_coeff=1e-3,
        normalize_advantage=True,
        normalize_advantage_exclude_dims=(-2,),  # per-agent advantage statistics
    )
    loss_module.set_keys(
        reward=("agents", "reward"),
        action=("agents", "action"),
        value=("agents", "state_value"),
        done=("agents", "done"),
        terminated=("agents", "terminated"),
    )
    loss_module.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.9)
    optim = torch.optim.Adam(loss_module.parameters(), lr=3e-4)

    start, total = time.time(), 0
    for batch in collector:
        # The env's done flags are per env: give each agent a copy, as the reward has.
        agent_shape = batch.get_item_shape(("next", "agents", "reward"))
        for key in ("done", "terminated"):
            done = batch.get(("next", key)).unsqueeze(-1).expand(agent_shape)
            batch.set(("next", "agents", key), done)
        with torch.no_grad():
            loss_module.value_estimator(
                batch,
                params=loss_module.critic_network_params,
                target_params=loss_module.target_critic_network_params,
            )
        total += batch.numel()
        buffer.extend(batch.reshape(-1))
        for _ in range(epochs):
            for _ in range(frames_per_batch // buffer.batch_size):
                losses = loss_module(buffer.sample())
                loss = losses["loss_objective"] + losses["loss_critic"] + losses["loss_entropy"]
                loss.backward()
                torch.nn.utils.clip_grad_norm_(loss_module.parameters(), 1.0)
                optim.step()
                optim.zero_grad()
        collector.update_policy_weights_()
        _log(total, frames, start, batch, loss_critic=losses["loss_critic"].item())
    collector.shutdown()
    return policy


def train(name: str, frames: int, seed: int = 0) -> TensorDictModuleBase:
    if name == "vdn":
        return train_vdn(frames, seed)
    return train_ppo(FACTORIES[name](seed=seed), frames, seed)


# --------------------------------------------------------------------------- I/O


def _atomic_write(path: Path, write) -> None:
    """Write via a temp file in the same directory, then ``os.replace`` it into place."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.chmod(tmp, 0o644)  # mkstemp creates the file readable by its owner only
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def save_team(name: str, policy: torch.nn.Module, out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    weights = (out / "policy.pt").resolve()
    _atomic_write(weights, lambda f: torch.save(policy.state_dict(), f))
    team = {
        "factory": f"examples.torchrl_teams:{name}_policy",
        "weights": str(weights),
        "task": CONTINUOUS_TASK if name == "mappo" else TASK,
        "label": f"{name} (TorchRL, navigation)",
    }
    text = yaml.safe_dump(team, sort_keys=False).encode()
    _atomic_write(out / "team.yaml", lambda f: f.write(text))
    return weights


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("train", help="train a team and save policy.pt + team.yaml")
    p.add_argument("team", choices=sorted(FACTORIES))
    p.add_argument("--frames", type=int, required=True, help="environment steps (summed over envs)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    untrained = evaluate(FACTORIES[args.team](seed=args.seed))
    start = time.time()
    policy = train(args.team, args.frames, args.seed)
    train_time = time.time() - start
    weights = save_team(args.team, policy, args.out)

    # Reload the saved weights into a fresh factory module, as a user would.
    fresh = FACTORIES[args.team]()
    fresh.load_state_dict(torch.load(weights, weights_only=True), strict=True)
    print(f"trained {args.team} for {train_time:.0f}s; saved {weights} and team.yaml")
    print(f"greedy mean team return over {EVAL_EPISODES} episodes (seed {EVAL_SEED}):")
    print(f"  untrained: {untrained:.3f}")
    print(f"  trained:   {evaluate(fresh):.3f}")


if __name__ == "__main__":
    main()
