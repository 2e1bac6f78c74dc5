"""Train the victim team: recurrent QMIX (or VDN) on the combat scenario or any task.

The training loop of ``recipes/train_team.py`` (its config, ``recipes/config/train_team.yaml`` with
the ``env`` group of ``recipes/config/env/``, is the schema of ``cfg``), in the library so that
other recipes, benchmarks and tests call it without importing a recipe::

    from torchrl_marl_attack.experiments import compose_config
    from torchrl_marl_attack.training import train_team
    train_team(compose_config("recipes/config", "train_team", ["env=vmas_navigation"]))   # doctest: +SKIP

The task is ``cfg.env.name``: ``combat`` (the battle of ``cfg.map`` against ``cfg.enemy_ai``)
or any name :func:`~torchrl_marl_attack.envs.make_task_env` takes (``vmas:<scenario>``,
``pettingzoo:<module>``) with ``cfg.env.kwargs`` and ``cfg.env.max_steps``; the checkpoint
records it, so that an evaluation rebuilds the same task from the file alone.

One run, top to bottom: a vectorised env, TorchRL's ``Collector`` with an
epsilon-greedy masked policy, whole episodes cut out of the stream into a
``TensorDictReplayBuffer``, the recurrent-correct QMIX loss, RMSprop with gradient
clipping and a hard target update, greedy evaluation every ``eval.interval`` steps,
a CSV (or TensorBoard / W&B) log, atomic checkpoints and resume after a kill.

Outputs in ``output_dir``: ``last.pt`` (resume state), ``best.safetensors`` and
``final.safetensors`` (team checkpoints, see :mod:`torchrl_marl_attack.pretrained`),
``evaluations.json``, and the logger's files.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType
from torchrl.objectives import HardUpdate, ValueEstimators
from torchrl.record.loggers import get_logger
from tqdm.auto import tqdm

from torchrl_marl_attack.data import EPISODE_KEYS, EpisodeAssembler
from torchrl_marl_attack.defences import FORCED_KEY, make_training_attack
from torchrl_marl_attack.evaluation import evaluate
from torchrl_marl_attack.modules import AgentQNetwork, make_exploration, make_mixer, make_team_policy, team_env
from torchrl_marl_attack.objectives import team_loss_class
from torchrl_marl_attack.pretrained import load_team, resolve_team_path, save_team
from torchrl_marl_attack.envs.tasks import make_task_env
from torchrl_marl_attack.envs.torchrl_env import check_device
from torchrl_marl_attack.seeding import seed_record
from torchrl_marl_attack.utils import atomic_json, atomic_torch_save, keep_freed_memory


def task_of(cfg: DictConfig) -> dict:
    """The task of a training config: ``{"name", "max_steps", "kwargs"}`` for :func:`make_task_env`.

    The combat env takes its map and scripted enemy from the top-level ``map`` and
    ``enemy_ai``, and any other :func:`~torchrl_marl_attack.make_env` argument from
    ``env.kwargs`` (e.g. ``{compile_battle: true}``).

    Example:
        >>> from omegaconf import OmegaConf
        >>> cfg = OmegaConf.create({"map": "3m", "enemy_ai": "sticky",
        ...                         "env": {"name": "combat", "kwargs": {"compile_battle": True}}})
        >>> task_of(cfg)["kwargs"]
        {'enemy_ai': 'sticky', 'compile_battle': True}
    """
    env = cfg.env
    kwargs = OmegaConf.to_container(env.kwargs, resolve=True) if env.get("kwargs") else {}
    if env.name == "combat":
        clash = sorted(set(kwargs) & {"map_name", "enemy_ai", "num_envs", "device", "seed", "stream"})
        if clash:
            raise ValueError(f"env.kwargs sets {clash}: the combat env takes them from the top-level config "
                             "(map, enemy_ai, env.num_envs, device, seed) and its streams; remove them from env.kwargs")
        return {"name": cfg.map, "max_steps": None, "kwargs": {"enemy_ai": cfg.enemy_ai, **kwargs}}
    return {"name": str(env.name), "max_steps": env.max_steps, "kwargs": kwargs}


def make_stability_loss(config, qnet, env, seed: int = 0):
    """The :class:`~torchrl_marl_attack.objectives.ActionStabilityLoss` of a ``stability`` config, or None.

    ``{weight, crafter, crafter_options, margin, samples, target}``; the crafter is built by
    :func:`~torchrl_marl_attack.attacks.make_crafter` with the env's layout and bounds (so an
    option the crafter does not take is refused here, before any battle).
    """
    if config is None:
        return None
    config = OmegaConf.to_container(config, resolve=True) if isinstance(config, DictConfig) else dict(config)
    valid = {"weight", "crafter", "crafter_options", "margin", "samples", "target"}
    unknown = sorted(set(config) - valid)
    if unknown:
        raise ValueError(f"unknown stability option(s) {unknown}; valid: {sorted(valid)}")
    weight = config.get("weight")
    if isinstance(weight, bool) or not isinstance(weight, (int, float)) or weight < 0:
        raise ValueError(f"stability.weight must be a number >= 0, got {weight!r}")
    from torchrl_marl_attack.attacks import make_crafter
    from torchrl_marl_attack.envs.tasks import observation_bounds
    from torchrl_marl_attack.objectives import ActionStabilityLoss

    crafter = make_crafter(config.get("crafter", "djsma"), layout=env.layout, bounds=observation_bounds(env),
                           **(config.get("crafter_options") or {}))
    return ActionStabilityLoss(qnet, crafter, margin=float(config.get("margin", 0.1)),
                               samples=int(config.get("samples", 256)), target=config.get("target", "lw"), seed=seed)


def train_team(cfg: DictConfig) -> dict:
    """Runs one training; returns the last evaluation summary."""
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(int(cfg.threads))
    keep_freed_memory()  # the updates' temporaries reuse freed memory (see its docstring)
    out = Path(cfg.output_dir)  # created by the first write: a refused setting leaves nothing behind
    device = check_device(cfg.device)

    # ---- env, networks, loss
    task = task_of(cfg)
    combat = cfg.env.name == "combat"

    def make(num_envs: int, stream: str):
        return make_task_env(task["name"], num_envs=num_envs, device=device, seed=cfg.seed, stream=stream,
                             max_steps=task["max_steps"], **task["kwargs"])

    base = make(cfg.env.num_envs, "train")
    qnet = AgentQNetwork(base.layout.size, base.n_actions, base.n_agents,
                         hidden_size=cfg.network.hidden_size, recurrent=cfg.network.recurrent).to(device)
    env = team_env(base, qnet)
    state_dim = base.observation_spec["state"].shape[-1]
    mixer = make_mixer(cfg.mixer.kind, base.n_agents, state_dim, cfg.mixer.embed_dim, device=device)
    if cfg.get("init_from"):  # fine-tune a trained team (its map and shapes must match)
        init = load_team(resolve_team_path(cfg.init_from), env=base, device=device)
        if init.qnet.config() != qnet.config():
            raise ValueError(f"init_from {cfg.init_from}: network {init.qnet.config()} != config {qnet.config()}")
        qnet.load_state_dict(init.qnet.state_dict())
        mixer.load_state_dict(init.mixer.state_dict())
        print(f"initialised from {cfg.init_from}")
    loss = team_loss_class(cfg.loss.get("name"), cfg.loss.get("_target_"))(qnet, mixer, double_q=cfg.loss.double_q)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.loss.gamma)
    target_updater = HardUpdate(loss, value_network_update_interval=cfg.target_update_interval)
    stability = make_stability_loss(cfg.get("stability"), qnet, base, seed=cfg.seed)  # victim-level robustness
    optimiser = torch.optim.RMSprop(loss.parameters(), lr=cfg.optim.lr, alpha=cfg.optim.alpha, eps=cfg.optim.eps)

    policy = make_team_policy(qnet)
    exploration = make_exploration(env, cfg.exploration.eps_start, cfg.exploration.eps_end, cfg.exploration.anneal_steps)
    explore_policy = TensorDictSequential(policy, exploration)
    # adversarial training (defences): every agent a potential adversary, after the exploration
    adversarial = cfg.get("adversarial")
    training_attack = eval_attack = None
    if adversarial is not None:
        training_attack = make_training_attack(adversarial, base, seed=cfg.seed, device=device)
        eval_attack = make_training_attack(adversarial, base, seed=cfg.seed + 1, device=device, p=1.0)
        explore_policy = TensorDictSequential(policy, exploration, training_attack)

    # in-run evaluations (which choose best.safetensors) draw from their own stream, never
    # from the training battles nor from those that selection and reports use
    eval_env = team_env(make(cfg.eval.episodes, "eval"), qnet)
    has_win = base.task.has_win
    score = "win_rate" if has_win else "mean_return"  # what best.safetensors is chosen on
    if adversarial is not None and adversarial.get("select_on", "mean") not in ("clean", "mean"):
        raise ValueError(f"adversarial.select_on={adversarial.select_on!r}; choose 'clean' (the clean score) or "
                         "'mean' (the mean of the clean and the attacked scores)")

    # ---- resume
    step, updates, episodes_seen, best = 0, 0, 0, -float("inf")  # best: the best in-run score so far
    history: list[dict] = []
    last = out / "last.pt"
    if cfg.resume and last.exists():
        state = torch.load(last, map_location=device, weights_only=True)
        loss.load_state_dict(state["loss"])
        optimiser.load_state_dict(state["optimiser"])
        exploration.eps.copy_(state["eps"])
        step, updates, episodes_seen, best = state["step"], state["updates"], state["episodes"], state["best_win"]
        history = json.loads(state["history"])
        torch.set_rng_state(state["rng"])
        base.set_seed(cfg.seed + step)
        print(f"resumed from {last} at step {step}")
    remaining = int(cfg.total_steps) - step
    if remaining <= 0:
        print(f"{last} is already at step {step} >= total_steps {cfg.total_steps}; nothing to do")
        return history[-1] if history else {}

    frames_per_batch = cfg.env.num_envs * cfg.env.rollout_length
    collector = Collector(env, explore_policy, frames_per_batch=frames_per_batch,
                          total_frames=int(math.ceil(remaining / frames_per_batch) * frames_per_batch),
                          device=device, exploration_type=ExplorationType.RANDOM,
                          auto_register_policy_transforms=False)  # team_env already has them
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer.episodes, device=device),
                                    sampler=RandomSampler(), batch_size=cfg.buffer.batch_episodes)
    assembler = EpisodeAssembler(cfg.env.num_envs, base.map.episode_limit,
                                 keys=None if training_attack is None else EPISODE_KEYS + [FORCED_KEY])
    out.mkdir(parents=True, exist_ok=True)
    logger = get_logger(cfg.logger.backend, logger_name=str(out), experiment_name=cfg.logger.exp_name)

    def save_checkpoint():
        atomic_torch_save({"loss": loss.state_dict(), "optimiser": optimiser.state_dict(), "eps": exploration.eps,
                           "step": step, "updates": updates, "episodes": episodes_seen, "best_win": best,
                           "history": json.dumps(history), "rng": torch.get_rng_state()}, last)

    def save_team_file(name: str, extra: dict):
        save_team(out / name, qnet, mixer, map_name=base.map.name, mixer_kind=cfg.mixer.kind, state_dim=state_dim,
                  mixer_embed_dim=cfg.mixer.embed_dim, config=OmegaConf.to_container(cfg, resolve=True),
                  extra={"seeds": {"train": seed_record("train", cfg.seed), "eval": seed_record("eval", cfg.seed)},
                         **({} if combat else {"task": task}), **extra},
                  enemy_ai=cfg.enemy_ai if combat else None)

    start = time.perf_counter()
    wall_offset = history[-1]["wall_s"] if history else 0.0  # wall time before a resume
    next_eval = (step // cfg.eval.interval + 1) * cfg.eval.interval
    next_ckpt = (step // cfg.checkpoint_interval + 1) * cfg.checkpoint_interval
    latest = history[-1].get("selection_score", history[-1][score]) if history else float("nan")
    bar = tqdm(total=int(cfg.total_steps), initial=step, unit="step", dynamic_ncols=True,
               desc=f"{base.map.name} {cfg.mixer.kind}")
    pending_updates = 0.0
    stop = False
    for batch in collector:
        step += batch.numel()
        exploration.step(batch.numel())
        episodes = assembler.add(batch)
        if episodes is not None:
            buffer.extend(episodes)
            episodes_seen += episodes.batch_size[0]
            pending_updates += cfg.buffer.updates_per_episode * episodes.batch_size[0]
        metrics = {}
        if len(buffer) >= max(cfg.buffer.warmup_episodes, cfg.buffer.batch_episodes):
            while pending_updates >= 1:
                pending_updates -= 1
                sample = buffer.sample().to(device)
                # drop the padding beyond the longest episode of the sample (as pymarl)
                length = int(sample.get(("collector", "mask")).any(0).nonzero().max()) + 1
                sample = sample[:, :length]
                out_td = loss(sample)
                total = out_td["loss"]
                if stability is not None:
                    reg = stability(sample)
                    total = total + float(cfg.stability.weight) * reg["loss_stability"]
                optimiser.zero_grad()
                total.backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(loss.parameters(), cfg.optim.grad_clip)
                optimiser.step()
                target_updater.step()
                updates += 1
                metrics = {"loss": out_td["loss"].item(), "q_total": out_td["q_total"].item(), "grad_norm": float(grad_norm)}
                if stability is not None:
                    metrics.update({k: reg[k].item() for k in ("loss_stability", "stability_margin", "stability_flipped")})
        else:
            pending_updates = 0.0
        collector.update_policy_weights_()
        if metrics:
            metrics.update(epsilon=float(exploration.eps), episodes=episodes_seen, updates=updates,
                           steps_per_s=(step - bar.initial) / (time.perf_counter() - start))
            for k, v in metrics.items():
                logger.log_scalar(f"train/{k}", v, step=step)

        if step >= next_eval or step >= cfg.total_steps:
            next_eval += cfg.eval.interval
            summary = evaluate(eval_env, policy).summary()
            summary.update(step=step, wall_s=wall_offset + time.perf_counter() - start)
            latest = summary[score]
            if eval_attack is not None:  # more eval-stream battles, an agent under attack in each
                attacked = evaluate(eval_env, TensorDictSequential(policy, eval_attack)).summary()
                summary[f"attacked_{score}"] = attacked[score]
                logger.log_scalar(f"eval/attacked_{score}", attacked[score], step=step)
                if adversarial.get("select_on", "mean") == "mean":
                    latest = (summary[score] + attacked[score]) / 2
                summary["selection_score"] = latest
            history.append(summary)
            for k in ("win_rate", "mean_return", "mean_length"):
                if k in summary:
                    logger.log_scalar(f"eval/{k}", summary[k], step=step)
            if latest > best:
                best = latest
                save_team_file("best.safetensors", {"eval": summary})
            atomic_json(history, out / "evaluations.json")
            if has_win and cfg.eval.stop_win_rate is not None and latest >= cfg.eval.stop_win_rate:
                stop = True
        if step >= next_ckpt or stop:
            next_ckpt += cfg.checkpoint_interval
            save_checkpoint()
        bar.update(batch.numel())
        bar.set_postfix(**({"win": f"{latest:.1%}"} if has_win else {"return": f"{latest:.2f}"}),
                        eps=f"{float(exploration.eps):.2f}", eps_done=episodes_seen)
        if stop or step >= cfg.total_steps:
            break
    bar.close()
    collector.shutdown()
    # final before last.pt: a kill between them leaves a finished run that a resume reports as finished
    save_team_file("final.safetensors", {"eval": history[-1] if history else {}})
    save_checkpoint()
    print(f"done: {step} steps, {episodes_seen} episodes, {updates} updates; last evaluation: {history[-1] if history else None}")
    return history[-1] if history else {}
