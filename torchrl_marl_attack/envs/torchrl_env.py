"""The combat scenario as a TorchRL environment.

:class:`CombatEnv` owns a VMAS ``Environment`` over
:class:`~torchrl_marl_attack.envs.scenario.CombatScenario`, steps the scenario's
batched battle directly, and exposes TorchRL's multi-agent key layout:

=====================================  ==========================================
key                                    value
=====================================  ==========================================
``("agents", "observation")``          float ``[*B, n_agents, obs_dim]`` in [-1, 1]
``("agents", "action_mask")``          bool ``[*B, n_agents, n_actions]``
``("agents", "action")``               categorical (long) ``[*B, n_agents]``
``"state"``                            float ``[*B, state_dim]`` for the mixer
``"reward"``                           float ``[*B, 1]`` team reward (max return 20)
``"done"``/``"terminated"``/``"truncated"``  bool ``[*B, 1]``
``"battle_won"``                       bool ``[*B, 1]``
=====================================  ==========================================

Why not ``torchrl.envs.VmasEnv``: it resets finished sub-environments one at a time
in a Python loop, reports the time limit as a termination, and returns infos as
float32; SMAC semantics need a truncation, boolean masks and a fast masked reset, so
this class resets through the scenario's vectorised ``reset_where`` instead.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase
from vmas.simulator.environment import Environment

from torchrl_marl_attack.envs.maps import MapSpec, get_map
from torchrl_marl_attack.envs.observations import state_size
from torchrl_marl_attack.envs.scenario import CombatScenario
from torchrl_marl_attack.seeding import check_stream, stream_seed

__all__ = ["CombatEnv", "make_env", "check_device"]


def check_device(device) -> torch.device:
    """``device`` as a ``torch.device`` that exists here, or a ValueError naming the valid ones."""
    try:
        device = torch.device(device)
    except (RuntimeError, TypeError) as err:
        raise ValueError(f"invalid device {device!r}: {err}; use 'cpu' or 'cuda[:N]'") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {str(device)!r} requested but CUDA is not available here; use device='cpu'")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ValueError(f"device {str(device)!r} does not exist; this machine has "
                             f"{torch.cuda.device_count()} CUDA device(s)")
    elif device.type != "cpu":
        raise ValueError(f"unsupported device {str(device)!r}; use 'cpu' or 'cuda[:N]'")
    return device


class CombatEnv(EnvBase):
    """Many SMAC-like battles in parallel, as one batched TorchRL env.

    Args:
        map_name: a registered map (``"3m"``, ``"8m"``, ``"2s3z"``, ``"3s5z"``, ...).
        num_envs: number of parallel battles (the env's batch size).
        device: ``"cpu"`` or a CUDA device.
        seed: seed of the start positions; a seeded run is reproducible bit for bit
            on the CPU.
        stream: the purpose of these battles, one of
            :data:`~torchrl_marl_attack.seeding.STREAMS` (``"train"``, ``"eval"``,
            ``"select"``, ``"report"``): the generator is seeded with
            ``stream_seed(stream, seed)``, so envs of different streams never play the
            same battles whatever their seeds. ``None`` (default) uses ``seed`` as the
            generator seed itself. The recipes always name their stream.
        last_action_obs: append the agent's last action one-hot to its observation.
        agent_id_obs: append the agent id one-hot (with the above: 96 for 2s3z).
        scripted_allies: the allies are driven by the scripted AI, their actions
            ignored (the mirror match used for calibration).
        validate_actions: check every action first (the default) with
            :meth:`Battle.check_actions <torchrl_marl_attack.envs.battle.Battle.check_actions>`:
            a float or bool dtype, a wrong shape, an index out of range or an action
            the mask forbids raises (``TypeError``/``ValueError``) before anything
            changes (two device synchronisations per step). ``validate_actions=False``
            is an explicit opt-out for speed: the caller guarantees legal actions
            (e.g. sampled under ``("agents", "action_mask")``); illegal ones give
            undefined results.
        absent_agents: allies that start every battle dead (diagnostic: the team
            without them; see ``recipes/table1.py``).
        enemy_ai: the scripted AI's targeting: ``"sticky"`` (default: keep a target
            while it is in sight), ``"nearest"`` or ``"focus"`` (the nearest or the
            weakest in range, each step); see :class:`~torchrl_marl_attack.envs.BattleConfig`.
        compile_battle: run the battle's rules through ``torch.compile``: the same
            trajectories bit for bit, a faster step once compiled (the first step of a
            new env compiles, tens of seconds on 2 cores); see
            :class:`~torchrl_marl_attack.envs.battle.Battle`. Default False. (TorchRL's
            own ``compile=`` of every env compiles ``step_and_maybe_reset`` whole,
            observations included, which is slower here at thousands of battles.)

    Example:
        >>> from torchrl_marl_attack import make_env
        >>> env = make_env("2s3z", num_envs=8, seed=0)
        >>> td = env.rollout(5)          # random legal actions
        >>> td["agents", "observation"].shape
        torch.Size([8, 5, 5, 96])
        >>> td["next", "state"].shape
        torch.Size([8, 5, 120])
    """

    _batch_locked = True

    def __init__(
        self,
        map_name: str | MapSpec = "2s3z",
        num_envs: int = 1,
        device="cpu",
        seed: int | None = None,
        last_action_obs: bool = True,
        agent_id_obs: bool = True,
        scripted_allies: bool = False,
        validate_actions: bool = True,
        absent_agents: tuple[int, ...] = (),
        enemy_ai: str = "sticky",
        stream: str | None = None,
        compile_battle: bool = False,
    ):
        self.stream = None if stream is None else check_stream(stream)
        if seed is not None and stream is not None:
            stream_seed(stream, seed)  # refuses a non-integer seed before anything is built
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if not isinstance(compile_battle, bool):
            raise ValueError(f"compile_battle must be True or False, got {compile_battle!r}")
        spec = get_map(map_name)
        device = check_device(device)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.map = spec
        self.num_envs = num_envs
        self.validate_actions = validate_actions
        self.vmas_env = Environment(
            CombatScenario(),
            num_envs=num_envs,
            device=device,
            continuous_actions=True,
            map_name=spec,
            last_action_obs=last_action_obs,
            agent_id_obs=agent_id_obs,
            scripted_allies=scripted_allies,
            absent_agents=tuple(absent_agents),
            enemy_ai=enemy_ai,
            seed=seed,
            compile_battle=compile_battle,
        )
        self.scenario: CombatScenario = self.vmas_env.scenario
        self.battle = self.scenario.battle
        self.layout = self.scenario.layout
        self.n_agents = self.battle.n_agents
        self.n_actions = self.battle.n_actions
        self._make_specs()
        if seed is not None or self.stream is not None:
            self._set_seed(seed)

    @property
    def task(self):
        """The battle as a :class:`~torchrl_marl_attack.envs.tasks.TaskInfo`: a win, and the no-op rule."""
        from torchrl_marl_attack.envs.tasks import TaskInfo

        return TaskInfo(name=self.map.name, n_agents=self.n_agents, n_actions=self.n_actions, obs_dim=self.layout.size,
                        state_dim=state_size(self.battle), episode_limit=self.map.episode_limit, has_win=True,
                        noop_means_dead=True)

    # ---------------------------------------------------------------- specs
    def _make_specs(self) -> None:
        B, A, n = self.num_envs, self.n_agents, self.n_actions
        d = self.device
        self.observation_spec = Composite(
            agents=Composite(
                observation=Bounded(-1.0, 1.0, shape=(B, A, self.layout.size), device=d),
                action_mask=Binary(n=n, shape=(B, A, n), device=d, dtype=torch.bool),
                shape=(B, A),
            ),
            state=Bounded(-1.0, 1.0, shape=(B, state_size(self.battle)), device=d),
            battle_won=Binary(n=1, shape=(B, 1), device=d, dtype=torch.bool),
            shape=(B,),
        )
        self.action_spec = Composite(
            agents=Composite(
                action=Categorical(n, shape=(B, A), device=d, dtype=torch.long, mask=self.scenario.mask.clone()),
                shape=(B, A),
            ),
            shape=(B,),
        )
        self.reward_spec = Composite(reward=Unbounded(shape=(B, 1), device=d), shape=(B,))
        self.done_spec = Composite(
            done=Categorical(2, shape=(B, 1), dtype=torch.bool, device=d),
            terminated=Categorical(2, shape=(B, 1), dtype=torch.bool, device=d),
            truncated=Categorical(2, shape=(B, 1), dtype=torch.bool, device=d),
            shape=(B,),
        )

    # ---------------------------------------------------------------- core
    def _set_seed(self, seed: int | None) -> None:
        seed = 0 if seed is None else seed
        self.battle.seed(seed if self.stream is None else stream_seed(self.stream, seed))

    def _observation_td(self) -> TensorDict:
        sc = self.scenario
        # keep the action spec's mask current, so env.rand_action() and random
        # rollouts (check_env_specs) only ever draw legal actions
        self.action_spec["agents", "action"].update_mask(sc.mask)
        return TensorDict(
            {
                "agents": TensorDict({"observation": sc.obs, "action_mask": sc.mask}, batch_size=(self.num_envs, self.n_agents)),
                "state": sc.state,
                "battle_won": self.battle.won[:, None],
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(self.num_envs)
        self.scenario.reset_where(mask)
        if mask is None:
            self.vmas_env.steps.zero_()
        else:
            self.vmas_env.steps.masked_fill_(mask, 0)
        out = self._observation_td()
        zeros = torch.zeros(self.num_envs, 1, dtype=torch.bool, device=self.device)
        out.update({"done": zeros, "terminated": zeros.clone(), "truncated": zeros.clone()})
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(("agents", "action"))
        if self.validate_actions:
            self._check_actions(action)
        # The scenario's batched step, without VMAS's Environment.step around it:
        # that wrapper converts actions agent by agent and clones every
        # observation and info per agent, which this env does not use. Checked
        # above (or opted out of): the scenario does not check again.
        sc = self.scenario
        sc._pending.copy_(action)
        sc.step_battle(sc._pending, validate=False)
        self.vmas_env.steps += 1
        result = sc.last_step
        out = self._observation_td()
        terminated, truncated = result["terminated"][:, None], result["truncated"][:, None]
        out.update(
            {
                "reward": result["reward"][:, None],
                "terminated": terminated,
                "truncated": truncated,
                "done": terminated | truncated,
            }
        )
        return out

    def _check_actions(self, action: torch.Tensor) -> None:
        """Raises unless ``action`` is one legal categorical action per agent and battle."""
        self.battle.check_actions(action, mask=self.scenario.mask, name="('agents', 'action')")


def make_env(map_name: str | MapSpec = "2s3z", num_envs: int = 1, device="cpu", seed: int | None = None, **kwargs) -> CombatEnv:
    """Builds a :class:`CombatEnv`: ``num_envs`` parallel battles of ``map_name``.

    Example:
        >>> from torchrl_marl_attack import make_env
        >>> env = make_env("3m", num_envs=4, seed=1)
        >>> env.n_agents, env.n_actions
        (3, 9)
    """
    return CombatEnv(map_name=map_name, num_envs=num_envs, device=device, seed=seed, **kwargs)
