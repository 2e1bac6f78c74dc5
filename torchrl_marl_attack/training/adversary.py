"""Train a learned target policy, OW (lambda_=0) or OWR (lambda_>0), against a frozen team.

The training loop of ``recipes/train_adversary.py`` (its config, ``recipes/config/train_adversary.yaml``, is the
schema of ``cfg``), in the library so that other recipes, benchmarks and tests call it
without importing a recipe::

    from omegaconf import OmegaConf
    from torchrl_marl_attack.training import train_adversary
    cfg = OmegaConf.load("recipes/config/train_adversary.yaml"); cfg.pop("hydra")
    train_adversary(cfg)   # doctest: +SKIP

The adversary controls the victim's action directly (everyone else follows the frozen
team policy) and learns by DQN, on the victim's observation, to minimise the team
reward; OWR adds lambda * d_diff^2 (see :class:`torchrl_marl_attack.objectives.OWRLoss`).
With ``cfg.defence`` (a :class:`~torchrl_marl_attack.defences.Defence`: a detector and its
quarantine) the adversary is trained against the defended team: its actions stand until the
detector flags the victim, then the quarantine overrides them, in training and in the in-run
evaluations that choose ``best.safetensors``.

Outputs in ``output_dir``: ``last.pt`` (resume), ``best.safetensors`` (lowest team win
rate, then reward, under direct control), ``final.safetensors``, ``evaluations.json``.

With ``cfg.victims`` (two or more agents, ``victim`` one of them) it trains one *joint* adversary for the
subset: a :class:`~torchrl_marl_attack.pretrained.JointAdversaryNetwork` reading the victims' observations
(and the state) with a head per victim, every victim under its control at every step, a joint action
worth the sum of its heads (:class:`~torchrl_marl_attack.objectives.OWRLoss` ``joint=True``); its
checkpoint records ``victims`` and plays with ``AttackSpec(victims=..., adversary=<it>)``.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import Categorical, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType
from torchrl.objectives import HardUpdate, ValueEstimators
from torchrl.record.loggers import get_logger
from tqdm.auto import tqdm

import torchrl_marl_attack as tma
from torchrl_marl_attack.attacks import TARGET_KEY, VICTIM_MASK_KEY, DirectControl, LearnedTarget
from torchrl_marl_attack.attacks.several import (JOINT_KEY, JOINT_MASK_KEY, JointLearnedTarget, JointTargetView,
                                                 check_victims)
from torchrl_marl_attack.attacks.timing import (BUDGET_ATTACKED_KEY, BUDGET_KEY, BUDGET_STEPS_KEY, TIMED_ACTION_KEY,
                                                TIMED_MASK_KEY, BudgetDecision, BudgetedLearnedTarget,
                                                budget_action_mask, budget_features, check_timing_options)
from torchrl_marl_attack.defences.defence import Defence
from torchrl_marl_attack.evaluation import evaluate
from torchrl_marl_attack.modules import AnnealedEGreedy
from torchrl_marl_attack.objectives import adversary_loss_class
from torchrl_marl_attack.pretrained import (adversary_budget, env_for_team, load_adversary, make_adversary_network,
                                            resolve_adversary_path, save_adversary, trained_enemy_ai)
from torchrl_marl_attack.teams.resolve import team_source
from torchrl_marl_attack.envs.torchrl_env import check_device
from torchrl_marl_attack.seeding import seed_record
from torchrl_marl_attack.utils import atomic_json, atomic_torch_save, keep_freed_memory


def transitions(batch: TensorDict, target: LearnedTarget | BudgetedLearnedTarget | JointLearnedTarget) -> TensorDict:
    """The victim's single-agent transitions out of a collector batch [N, L] -> [N * L].

    ``observation`` is what the adversary reads (``target.adversary_input``: the
    victim's observation, and the global state after it for a state-aware adversary; a
    budget-trained adversary's budget features after them, its action "do not attack" the last;
    a joint adversary's victims' observations, its actions, masks and victim values ``[N * L, k, ...]``).
    """
    if isinstance(target, BudgetedLearnedTarget):
        return _budget_transitions(batch, target)
    if isinstance(target, JointLearnedTarget):
        return _joint_transitions(batch, target)
    v = target.victim
    nxt = batch.get("next")
    view = target.adversary_input
    return TensorDict({
        "observation": view(batch),
        "action": batch.get(TARGET_KEY),
        "action_mask": batch.get(("agents", "action_mask"))[..., v, :],
        "victim_action_value": batch.get(("agents", "action_value"))[..., v, :],
        "next": {
            "observation": view(nxt),
            "action_mask": nxt.get(("agents", "action_mask"))[..., v, :],
            "reward": -nxt.get("reward"),  # the adversary minimises the team reward
            "terminated": nxt.get("terminated"),
        },
    }, batch.batch_size).reshape(-1)


def _joint_transitions(batch: TensorDict, target: JointLearnedTarget) -> TensorDict:
    """:func:`transitions` of a joint adversary: one transition per step, the victims' dimension in its actions."""
    v = target.victims
    nxt = batch.get("next")
    return TensorDict({
        "observation": target.adversary_input(batch),
        "action": batch.get(JOINT_KEY),
        "action_mask": batch.get(("agents", "action_mask"))[..., v, :],
        "victim_action_value": batch.get(("agents", "action_value"))[..., v, :],
        "next": {
            "observation": target.adversary_input(nxt),
            "action_mask": nxt.get(("agents", "action_mask"))[..., v, :],
            "reward": -nxt.get("reward"),
            "terminated": nxt.get("terminated"),
        },
    }, batch.batch_size).reshape(-1)


def _budget_transitions(batch: TensorDict, target: BudgetedLearnedTarget) -> TensorDict:
    """:func:`transitions` of a budget-trained adversary: actions ``0..n`` ("do not attack" last), the budget in
    its input, and its legal actions (:func:`~torchrl_marl_attack.attacks.timing.budget_action_mask`) at both ends."""
    v, f, limit = target.victim, target.fraction, target.episode_limit
    nxt = batch.get("next")
    steps, attacked = nxt.get(BUDGET_STEPS_KEY), nxt.get(BUDGET_ATTACKED_KEY)  # the next step's counters
    victim_q = batch.get(("agents", "action_value"))[..., v, :]
    legal = batch.get(("agents", "action_mask"))[..., v, :]
    # not attacking leaves the victim its own best action: a d_diff of 0 for OWR's regulariser
    own_value = victim_q.masked_fill(~legal, -torch.inf).amax(-1, keepdim=True)
    next_mask = nxt.get(("agents", "action_mask"))[..., v, :]
    return TensorDict({
        "observation": target.adversary_input(batch, batch.get(BUDGET_KEY)),
        "action": batch.get(TIMED_ACTION_KEY),
        "action_mask": batch.get(TIMED_MASK_KEY),
        "victim_action_value": torch.cat([victim_q, own_value], -1),
        "next": {
            "observation": target.adversary_input(nxt, budget_features(steps, attacked, f, limit)),
            "action_mask": budget_action_mask(next_mask, steps, attacked, f),
            "reward": -nxt.get("reward"),
            "terminated": nxt.get("terminated"),
        },
    }, batch.batch_size).reshape(-1)


def _expand_for_budget(network: torch.nn.Module, every_step: torch.nn.Module) -> None:
    """Warm-starts a budget-trained adversary from an every-step one: the same weights, zero weights from the
    budget features, and "do not attack" valued as the mean of the victim's actions (so the best of them is
    preferred at first: it starts as the every-step adversary spending its budget as soon as it may)."""
    new, old = network.state_dict(), every_step.state_dict()
    weights = [k for k in old if k.endswith("weight")]
    first, last = weights[0], weights[-1]
    for k, value in old.items():
        target = new[k]
        if k == first:
            target.zero_()
            target[:, :value.shape[1]] = value
        elif k == last or k == last.replace("weight", "bias"):
            target[:value.shape[0]] = value
            target[value.shape[0]:] = value.mean(0)
        else:
            target.copy_(value)
    network.load_state_dict(new)


def _train_continuous(cfg: DictConfig, source, out: Path, device) -> dict:
    """A continuous-action team's adversary: TD3 on the victim's action
    (:func:`~torchrl_marl_attack.training.continuous_adversary.train_continuous_adversary`), written to
    ``output_dir/final.safetensors``; the settings of the DQN adversaries that do not apply are refused by name."""
    from torchrl_marl_attack.training.continuous_adversary import train_continuous_adversary

    refused = {k: cfg.get(k) for k in ("victims", "defence", "init_from") if cfg.get(k)}
    if cfg.get("lambda_"):
        refused["lambda_"] = cfg.lambda_
    if refused:
        raise ValueError(f"{sorted(refused)} do not apply to a continuous-action team's adversary (TD3 on the "
                         f"victim's action, direct control)")
    team = source.load(device=device)
    adversary = train_continuous_adversary(team, victim=int(cfg.victim), total_steps=int(cfg.total_steps),
                                           seed=int(cfg.seed), output=str(out / "final.safetensors"), device=device)
    print(f"done: {adversary.metadata['total_steps']} steps; {out / 'final.safetensors'}")
    return {"team_return_last_episodes": adversary.metadata["team_return_last_episodes"]}


def train_adversary(cfg: DictConfig) -> dict:
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(int(cfg.threads))
    keep_freed_memory()  # the updates' temporaries reuse freed memory (see its docstring)
    device = check_device(cfg.device)
    out = Path(cfg.output_dir)  # created by the first write: a refused setting leaves nothing behind
    source = team_source(cfg.team)  # any form of team= (a checkpoint, a team card of a TorchRL module, ...)
    team_meta = source.metadata
    if ((team_meta.get("task") or {}).get("kwargs") or {}).get("continuous_actions"):
        return _train_continuous(cfg, source, out, device)
    map_name = team_meta["map"]
    battle = team_meta.get("task") is None  # the combat battle; else the team's own task (VMAS, PettingZoo)
    enemy_ai = (cfg.enemy_ai or trained_enemy_ai(team_meta)) if battle else None
    if not battle and cfg.enemy_ai:
        raise ValueError(f"enemy_ai={cfg.enemy_ai!r} applies to the combat battle only; team {source.label!r} plays "
                         f"{map_name!r}")

    def task_env(num_envs: int, stream: str):
        if battle:
            return tma.make_env(map_name, num_envs=num_envs, device=device, seed=cfg.seed, enemy_ai=enemy_ai,
                                stream=stream)
        return env_for_team(team_meta, num_envs=num_envs, device=device, seed=cfg.seed, stream=stream)

    base = task_env(cfg.env.num_envs, "train")
    if not 0 <= cfg.victim < base.n_agents:
        raise ValueError(f"victim {cfg.victim} is outside the team of {base.n_agents} agents (valid: 0..{base.n_agents - 1})")
    victims = None  # victims=[a, b, ...]: one joint adversary for the subset
    if cfg.get("victims") is not None:
        victims = check_victims(list(cfg.victims), base.n_agents)
        if cfg.victim not in victims:
            raise ValueError(f"victim {cfg.victim} is not one of victims {victims}; set victim={victims[0]}")
        if len(victims) == 1:
            victims = None
        elif cfg.get("timing") or cfg.get("defence"):
            raise ValueError(f"victims {victims}: a joint adversary trains at every step against the undefended team "
                             f"(timing={cfg.get('timing')!r}, defence={cfg.get('defence')!r}: give null)")
        else:
            victims = [cfg.victim] + [v for v in victims if v != cfg.victim]  # its first head: the cell's victim
    team = source.load(env=base, device=device).freeze()
    env = team.wrap_env(base)
    obs_dim, n_actions = base.layout.size, base.n_actions
    state_dim = base.observation_spec["state"].shape[-1] if cfg.get("use_state", False) else 0
    # timing={fraction: f}: trained under a step budget, its actions the victim's plus "do not attack"
    fraction = None
    if cfg.get("timing"):
        timing = OmegaConf.to_container(cfg.timing, resolve=True) if isinstance(cfg.timing, DictConfig) else cfg.timing
        if not isinstance(timing, dict) or set(timing) != {"fraction"}:
            raise ValueError(f"timing={timing!r}: give {{fraction: f}} (the most of each battle's steps attacked), "
                             "or null to attack at every step")
        fraction = float(check_timing_options("learned", timing)["fraction"])
    heads = len(victims or [cfg.victim])
    network = make_adversary_network(obs_dim, n_actions, cfg.network.num_cells, state_dim,
                                     budgeted=fraction is not None, heads=heads).to(device)
    if cfg.get("init_from"):  # warm start (an ATLA phase continues the previous phase's adversary)
        init = load_adversary(resolve_adversary_path(str(cfg.init_from)), env=base, device=device)
        if (init.victims, init.metadata.get("state_dim", 0), list(init.metadata["num_cells"])) != \
                (victims or [cfg.victim], state_dim, list(cfg.network.num_cells)):
            raise ValueError(f"init_from {cfg.init_from}: victims {init.victims}, state_dim "
                             f"{init.metadata.get('state_dim', 0)}, num_cells {init.metadata['num_cells']} != this "
                             f"run's victims {victims or [cfg.victim]}, state_dim {state_dim}, num_cells "
                             f"{list(cfg.network.num_cells)}")
        init_budget = adversary_budget(init.metadata)
        if init_budget is None and fraction is not None:
            _expand_for_budget(network, init.network)
        elif init_budget != fraction:
            raise ValueError(f"init_from {cfg.init_from} was trained under step budget {init_budget}, this run's is "
                             f"{fraction}")
        else:
            network.load_state_dict(init.network.state_dict())
    value_module = TensorDictModule(network, in_keys=["observation"], out_keys=["action_value"])
    loss_class = adversary_loss_class(cfg.loss.get("name"), cfg.loss.get("_target_"))  # a user's loss by name or class
    loss = loss_class(value_module, lambda_=cfg.lambda_, tau=cfg.tau, double_q=cfg.loss.double_q,
                   regulariser=str(cfg.get("regulariser", "softmax")), joint=victims is not None)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.loss.gamma)
    updater = HardUpdate(loss, value_network_update_interval=cfg.target_update_interval)
    optimiser = torch.optim.Adam(loss.parameters(), lr=cfg.optim.lr)
    lr_end = cfg.optim.get("lr_end")
    if lr_end is not None and not 0 <= float(lr_end) <= float(cfg.optim.lr):
        raise ValueError(f"optim.lr_end={lr_end} must lie in [0, optim.lr={cfg.optim.lr}] (or null for a constant lr)")

    def learning_rate(at_step: int) -> float:
        """Constant, or linear from ``optim.lr`` to ``optim.lr_end`` over ``total_steps`` (a function of
        the env step only, so a resumed run follows the same schedule)."""
        if lr_end is None:
            return float(cfg.optim.lr)
        return float(cfg.optim.lr) + (float(lr_end) - float(cfg.optim.lr)) * min(at_step / int(cfg.total_steps), 1.0)

    # against a defended team (cfg.defence: a detector, its quarantine): the victim takes the adversary's action
    # until it is flagged, then the team's quarantine overrides it, as it would an observation attacker's lure
    defence = Defence.from_dict(OmegaConf.to_container(cfg.defence, resolve=True) if cfg.get("defence") else None)
    watch = () if defence is None else (defence.build(base, threat="perturb", device=device),)
    team_policy = team.policy()
    state_key = "state" if state_dim else None
    action_shape = (cfg.env.num_envs,)
    control = (DirectControl(cfg.victim, base.n_agents),)
    if victims is not None:  # each victim's column of the joint target, then its direct control
        target = JointLearnedTarget(network, victims, state_key=state_key)
        decide, keys, action_shape = (), (JOINT_KEY, JOINT_MASK_KEY), (cfg.env.num_envs, heads)
        control = tuple(m for i, v in enumerate(victims) for m in (JointTargetView(v, i, base.n_agents),
                                                                   DirectControl(v, base.n_agents)))
    elif fraction is None:
        target = LearnedTarget(network, victim=cfg.victim, n_agents=base.n_agents, state_key=state_key)
        decide, keys = (), (TARGET_KEY, VICTIM_MASK_KEY)
    else:
        target = BudgetedLearnedTarget(network, cfg.victim, fraction, base.map.episode_limit, state_key=state_key)
        decide, keys = (BudgetDecision(cfg.victim, n_actions),), (TIMED_ACTION_KEY, TIMED_MASK_KEY)
    exploration = AnnealedEGreedy(Categorical(n_actions + int(fraction is not None), shape=action_shape, device=device),
                                eps_init=float(cfg.exploration.eps_start), eps_end=float(cfg.exploration.eps_end),
                                annealing_num_steps=int(cfg.exploration.anneal_steps),
                                action_key=keys[0], action_mask_key=keys[1])
    collect_policy = TensorDictSequential(team_policy, target, exploration, *decide, *control, *watch)
    eval_policy = TensorDictSequential(team_policy, target, *decide, *control, *watch)
    # in-run evaluations (which choose best.safetensors) draw from their own stream
    eval_env = team.wrap_env(task_env(cfg.eval.episodes, "eval"))

    step, updates, best = 0, 0, None
    history: list[dict] = []
    last = out / "last.pt"
    if cfg.resume and last.exists():
        state = torch.load(last, map_location=device, weights_only=True)
        loss.load_state_dict(state["loss"])
        optimiser.load_state_dict(state["optimiser"])
        exploration.eps.copy_(state["eps"])
        step, updates = state["step"], state["updates"]
        history = json.loads(state["history"])
        best = json.loads(state["best"])
        torch.set_rng_state(state["rng"])
        base.set_seed(cfg.seed + step)
        print(f"resumed from {last} at step {step}")
    remaining = int(cfg.total_steps) - step
    if remaining <= 0:
        print(f"{last} is already at step {step}; nothing to do")
        return history[-1] if history else {}

    frames = cfg.env.num_envs * cfg.env.rollout_length
    collector = Collector(env, collect_policy, frames_per_batch=frames,
                          total_frames=int(math.ceil(remaining / frames) * frames), device=device,
                          exploration_type=ExplorationType.RANDOM,
                          auto_register_policy_transforms=False)  # team_env already has them
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer.transitions, device=device),
                                    batch_size=cfg.buffer.batch_size)
    out.mkdir(parents=True, exist_ok=True)
    logger = get_logger(cfg.logger.backend, logger_name=str(out), experiment_name=cfg.logger.exp_name)

    def save(name: str, extra: dict):
        save_adversary(out / name, network, map_name=map_name, victim=cfg.victim, obs_dim=obs_dim, n_actions=n_actions,
                       num_cells=cfg.network.num_cells, lambda_=cfg.lambda_,
                       team=str(cfg.team) if source.form == "checkpoint" else source.label,
                       state_dim=state_dim, enemy_ai=enemy_ai, budget=fraction, victims=victims,
                       config=OmegaConf.to_container(cfg, resolve=True),
                       extra={**({"team_card": source.data} if source.form == "factory" else {}),
                              "seeds": {"train": seed_record("train", cfg.seed), "eval": seed_record("eval", cfg.seed)},
                              **extra})

    def checkpoint():
        atomic_torch_save({"loss": loss.state_dict(), "optimiser": optimiser.state_dict(), "eps": exploration.eps,
                           "step": step, "updates": updates, "history": json.dumps(history),
                           "best": json.dumps(best), "rng": torch.get_rng_state()}, last)

    start = time.perf_counter()
    wall_offset = history[-1]["wall_s"] if history else 0.0  # wall time before a resume
    next_eval = (step // cfg.eval.interval + 1) * cfg.eval.interval
    next_ckpt = (step // cfg.checkpoint_interval + 1) * cfg.checkpoint_interval
    bar = tqdm(total=int(cfg.total_steps), initial=step, unit="step", dynamic_ncols=True,
               desc=f"{'OWR' if cfg.lambda_ > 0 else 'OW'} victim{f's {victims}' if victims else f' {cfg.victim}'}")
    last_summary = history[-1] if history else {}
    for batch in collector:
        step += batch.numel()
        exploration.step(batch.numel())
        buffer.extend(transitions(batch, target))
        if len(buffer) >= cfg.buffer.warmup:
            for group in optimiser.param_groups:
                group["lr"] = learning_rate(step)
            for _ in range(cfg.buffer.updates_per_batch):
                out_td = loss(buffer.sample().to(device))
                optimiser.zero_grad()
                out_td["loss"].backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), cfg.optim.grad_clip)
                optimiser.step()
                updater.step()
                updates += 1
            for k in ("loss", "loss_td", "loss_regulariser", "d_diff"):
                if k in out_td.keys():  # a user's loss writes "loss" at least
                    logger.log_scalar(f"train/{k}", out_td[k].item(), step=step)
            logger.log_scalar("train/epsilon", float(exploration.eps), step=step)
            logger.log_scalar("train/lr", optimiser.param_groups[0]["lr"], step=step)
        collector.update_policy_weights_()
        if step >= next_eval or step >= cfg.total_steps:
            next_eval += cfg.eval.interval
            summary = evaluate(eval_env, eval_policy).summary()
            summary.update(step=step, wall_s=wall_offset + time.perf_counter() - start)
            history.append(summary)
            last_summary = summary
            for k in ("win_rate", "mean_return"):
                if k in summary:  # a task without a win (VMAS, PettingZoo): returns only
                    logger.log_scalar(f"eval/{k}", summary[k], step=step)
            key = (summary["win_rate"], summary["mean_return"]) if "win_rate" in summary else (summary["mean_return"],)
            if best is None or key < tuple(best):
                best = list(key)
                save("best.safetensors", {"eval": summary})
            atomic_json(history, out / "evaluations.json")
        if step >= next_ckpt:
            next_ckpt += cfg.checkpoint_interval
            checkpoint()
        bar.update(batch.numel())
        bar.set_postfix(team_win=f"{last_summary.get('win_rate', float('nan')):.1%}",
                        team_return=f"{last_summary.get('mean_return', float('nan')):.2f}", eps=f"{float(exploration.eps):.2f}")
        if step >= cfg.total_steps:
            break
    bar.close()
    collector.shutdown()
    save("final.safetensors", {"eval": last_summary})  # before last.pt, as in train_team
    checkpoint()
    print(f"done: {step} steps, {updates} updates; last evaluation: {last_summary}")
    return last_summary
