"""Export a BenchMARL policy as data for torchrl-marl-attack (run it in BenchMARL's own environment).

BenchMARL 1.5.2 needs ``torchrl<0.12``, this project torchrl 0.15, so the two do not share a venv; this
script crosses between them with plain files: ``policy.safetensors`` (the policy's ``MultiAgentMLP``
weights) and ``policy.json`` (its arguments, keys and task; the format of
``torchrl_marl_attack.teams.benchmarl``). It imports nothing of torchrl-marl-attack.

In a venv with BenchMARL (``pip install torch==2.13.0 torchrl==0.11.1 "tensordict<0.12" benchmarl==1.5.2
vmas safetensors``)::

    # a few minutes of BenchMARL's MAPPO on VMAS navigation, discrete actions, then the export
    python examples/benchmarl_export.py train --algorithm mappo --task navigation --frames 300000 --out runs/benchmarl
    # or the export of a run you have (BenchMARL's checkpoint, its .hydra folder beside it)
    python examples/benchmarl_export.py export --checkpoint outputs/.../checkpoints/checkpoint_300000.pt --out runs/benchmarl

Both also play the exported policy deterministically in BenchMARL's env (``--episodes`` battles, VMAS
seed ``--seed``) and write that return into ``policy.json`` (``evaluation``), for the clean cell to be
compared with; then, in this project's venv::

    tma robustness 'team={format: benchmarl, export: runs/benchmarl/policy.json}'
"""

from __future__ import annotations

import argparse
import json
import os

import torch

EXPORT_FORMAT = "torchrl_marl_attack.benchmarl_policy/1"  # torchrl_marl_attack.teams.benchmarl.EXPORT_FORMAT


def write_export(mlp, *, in_key, out_key, kind: str, group: str, task: dict, algorithm: str, out: str,
                 evaluation: dict | None = None) -> str:
    """Writes ``policy.safetensors`` + ``policy.json`` for a ``torchrl.modules.MultiAgentMLP`` ``mlp`` (each file
    atomically: a temporary file renamed onto its name). Returns the JSON's path."""
    from safetensors.torch import save_file

    import torchrl
    from torchrl.modules import MultiAgentMLP

    if not isinstance(mlp, MultiAgentMLP):
        raise TypeError(f"the policy's model must be a torchrl MultiAgentMLP (BenchMARL's Mlp), got {type(mlp).__name__}")
    os.makedirs(out, exist_ok=True)
    model = {"n_agent_inputs": int(mlp.n_agent_inputs), "n_agent_outputs": int(mlp.n_agent_outputs),
             "n_agents": int(mlp.n_agents), "centralized": bool(mlp.centralized),
             "share_params": bool(mlp.share_params), "depth": mlp.depth,
             "num_cells": list(mlp.num_cells) if not isinstance(mlp.num_cells, int) else mlp.num_cells,
             "activation_class": mlp.activation_class.__name__}
    spec = {"format": EXPORT_FORMAT, "model": model, "group": group, "in_key": list(_tuple(in_key)),
            "out_key": list(_tuple(out_key)), "kind": kind, "task": task, "algorithm": algorithm,
            "versions": {"torch": torch.__version__, "torchrl": torchrl.__version__, "benchmarl": _benchmarl_version()},
            "weights": "policy.safetensors"}
    if evaluation is not None:
        spec["evaluation"] = evaluation
    # tensors only: torchrl 0.11's MultiAgentMLP state dict also holds its parameters' torch.Size entries
    weights = {k: v.detach().cpu().contiguous() for k, v in mlp.state_dict().items() if isinstance(v, torch.Tensor)}
    _atomic(os.path.join(out, "policy.safetensors"), lambda tmp: save_file(weights, tmp))
    path = os.path.join(out, "policy.json")
    _atomic(path, lambda tmp: open(tmp, "w").write(json.dumps(spec, indent=2)))
    return path


def _tuple(key):
    return (key,) if isinstance(key, str) else tuple(key)


def _atomic(path, write):
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _benchmarl_version():
    try:
        import benchmarl

        return getattr(benchmarl, "__version__", "unknown")
    except ImportError:
        return None


# ----------------------------------------------------------------------------- BenchMARL's side


def _policy_model(experiment, group: str):
    """The ``Mlp`` model of ``group`` in the experiment's policy, its MultiAgentMLP and keys."""
    from benchmarl.models.mlp import Mlp

    found = [m for m in experiment.policy.modules() if isinstance(m, Mlp) and getattr(m, "agent_group", group) == group]
    if not found:
        raise SystemExit(f"no BenchMARL Mlp model for group {group!r} in the policy; the exporter reads MLP policies")
    model = found[0]
    if len(model.in_keys) != 1:
        raise SystemExit(f"the policy model reads {model.in_keys}; the exporter reads one observation key")
    return model


def _task_of(experiment) -> dict:
    name = experiment.task.name.lower()
    config = dict(experiment.task.config)
    max_steps = config.pop("max_steps", None) or experiment.max_steps
    return {"name": f"vmas:{name}", "max_steps": int(max_steps), "kwargs": config}


def _evaluate(experiment, episodes: int, seed: int) -> dict:
    """BenchMARL's policy, deterministic, on ``episodes`` parallel episodes of its own env seeded ``seed``: the
    mean over episodes of the summed team reward (the mean over agents), as this project's clean cell."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    env = experiment.task.get_env_fun(num_envs=episodes, continuous_actions=False, seed=seed, device="cpu")()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.rollout(experiment.max_steps, experiment.policy, break_when_any_done=False)
    team_reward = td["next", "agents", "reward"].mean(-2).squeeze(-1)  # [episodes, T]
    done = td["next", "done"].reshape(episodes, -1).long()
    before_first_done = (done.cumsum(-1) - done) == 0  # each episode up to and including its first done
    return {"episodes": episodes, "seed": seed, "mean_return": float((team_reward * before_first_done).sum(1).mean()),
            "note": "BenchMARL's env, VMAS seed as given (this project: stream=None); each episode to its first done"}


def _experiment(algorithm: str, task: str, frames: int, seed: int, folder: str, minibatch_iters: int | None = None):
    from benchmarl.algorithms import IppoConfig, MappoConfig, QmixConfig, VdnConfig
    from benchmarl.environments import VmasTask
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    os.makedirs(folder, exist_ok=True)
    algorithms = {"mappo": MappoConfig, "ippo": IppoConfig, "qmix": QmixConfig, "vdn": VdnConfig}
    config = ExperimentConfig.get_from_yaml()
    config.prefer_continuous_actions = False
    config.max_n_frames = frames
    config.loggers = []
    config.save_folder = folder
    config.checkpoint_at_end = True
    config.evaluation = False
    config.sampling_device = config.train_device = "cpu"
    if minibatch_iters is not None:  # BenchMARL's default (45 passes over each on-policy batch) is slow on CPU
        config.on_policy_n_minibatch_iters = minibatch_iters
    return Experiment(task=getattr(VmasTask, task.upper()).get_from_yaml(),
                      algorithm_config=algorithms[algorithm].get_from_yaml(), model_config=MlpConfig.get_from_yaml(),
                      critic_model_config=MlpConfig.get_from_yaml(), seed=seed, config=config)


def _export(experiment, algorithm: str, out: str, episodes: int, seed: int) -> str:
    group = "agents"
    model = _policy_model(experiment, group)
    kind = "value" if algorithm in ("qmix", "vdn", "iql") else "policy"
    evaluation = _evaluate(experiment, episodes, seed) if episodes else None
    path = write_export(model.mlp, in_key=model.in_keys[0], out_key=model.out_key, kind=kind, group=group,
                        task=_task_of(experiment), algorithm=algorithm, out=out, evaluation=evaluation)
    print(f"wrote {path}" + (f"; BenchMARL's deterministic return {evaluation['mean_return']:.3f} on {episodes} "
                             f"episodes of VMAS seed {seed}" if evaluation else ""))
    return path


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train", help="train with BenchMARL, then export")
    train.add_argument("--algorithm", default="mappo", choices=["mappo", "ippo", "qmix", "vdn"])
    train.add_argument("--task", default="navigation")
    train.add_argument("--frames", type=int, default=300_000)
    train.add_argument("--minibatch-iters", type=int, default=None,
                       help="on-policy passes over each batch (BenchMARL's default: 45)")
    export = sub.add_parser("export", help="export a BenchMARL checkpoint")
    export.add_argument("--checkpoint", required=True)
    export.add_argument("--algorithm", default=None, help="default: the checkpoint's")
    for p in (train, export):
        p.add_argument("--out", required=True)
        p.add_argument("--seed", type=int, default=0, help="training seed; also the evaluation's VMAS seed")
        p.add_argument("--episodes", type=int, default=200, help="BenchMARL-side evaluation episodes (0: none)")
    args = parser.parse_args(argv)
    if args.command == "train":
        torch.set_num_threads(1)
        experiment = _experiment(args.algorithm, args.task, args.frames, args.seed, args.out, args.minibatch_iters)
        experiment.run()
        _export(experiment, args.algorithm, args.out, args.episodes, args.seed)
    else:
        from benchmarl.hydra_config import reload_experiment_from_file

        experiment = reload_experiment_from_file(args.checkpoint)
        algorithm = args.algorithm or type(experiment.algorithm_config).__name__.replace("Config", "").lower()
        _export(experiment, algorithm, args.out, args.episodes, args.seed)


if __name__ == "__main__":
    main()
