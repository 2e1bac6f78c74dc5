"""The attacked policy of an :class:`~torchrl_marl_attack.attacks.AttackSpec`."""

from __future__ import annotations

from tensordict.nn import TensorDictSequential

from torchrl_marl_attack.attacks.access import access_mode
from torchrl_marl_attack.attacks.aware import DetectorAwareTarget
from torchrl_marl_attack.attacks.observation import ObservationAttack
from torchrl_marl_attack.attacks.several import (JointLearnedTarget, JointQMixWorst, JointTargetView,
                                                 SeveralVictimsAttack, SeveralVictimsOutcome)
from torchrl_marl_attack.attacks.targets import DirectControl
from torchrl_marl_attack.attacks.timing import TIMING_REGISTRY, AttackTiming, BudgetDecision, BudgetedLearnedTarget, check_learned_budget
from torchrl_marl_attack.attacks.factory import make_crafter, make_direct_control_policy, make_target_policy
from torchrl_marl_attack.attacks.observation import make_observation_attack_policy
from torchrl_marl_attack.attacks.spec import LEARNED_TARGETS, AttackSpec, check_victim
from torchrl_marl_attack.envs.tasks import observation_bounds
from torchrl_marl_attack.pretrained import (
    PRETRAINED_ADVERSARIES,
    adversary_budget,
    load_adversary,
    load_pretrained_adversary,
    resolve_adversary_path,
    shipped_adversary_name,
)

__all__ = ["build_attack_policy", "check_team_access"]


def _absent_agents(env) -> tuple:
    """The allies ``env`` removes from every battle (``()`` for an env without a battle config)."""
    config = getattr(getattr(env, "battle", None), "config", None)
    return tuple(getattr(config, "absent_agents", ()) or ())


def build_attack_policy(spec: AttackSpec, team, env, device=None, detector=None) -> TensorDictSequential:
    """The TensorDict policy that plays ``spec`` with ``team`` in ``env``; every check before any battle.

    * ``none`` and ``absent``: the team's greedy policy. ``absent`` removes the victim
      through the env, not the policy: ``env`` must be built with
      ``absent_agents=(spec.victim,)`` (``make_env(..., absent_agents=(victim,))``), and
      an env whose battle does not have the victim absent is refused, so that the clean
      team is never evaluated under the name ``absent``;
    * ``direct``: :func:`~torchrl_marl_attack.attacks.make_direct_control_policy` with the
      target policy (the victim's action replaced by the target's);
      with several victims and ``target="qmix_worst_joint"``, one
      :class:`~torchrl_marl_attack.attacks.several.JointQMixWorst` picks the subset's joint
      target (exact over the product of their actions while it is small); with several victims,
      ``ow`` / ``owr`` and ``spec.adversary``, that adversary must be a joint one trained for exactly
      these victims (:class:`~torchrl_marl_attack.attacks.several.JointLearnedTarget` picks the joint target);
    * ``perturb``: :func:`~torchrl_marl_attack.attacks.make_observation_attack_policy`
      with the crafter (built with ``env.layout``, for ``continuous_only``) and the
      victim's Q-function as ``spec.access`` allows
      (:mod:`~torchrl_marl_attack.attacks.access`): ``white_box``
      ``team.q_function(td, victim)``; ``queries`` the same behind a
      :class:`~torchrl_marl_attack.attacks.access.QueryAccess` (values only, queries
      counted); ``transfer`` the surrogate team's (loaded with ``env``: another map or
      size is refused), whose GRU state a
      :class:`~torchrl_marl_attack.attacks.access.SurrogateTracker` carries; moved to ``device``.
      The target policies read the real team's clean Q-values in every access
      (step 1 needs only black-box access to the team's actions for OW / OWR; LW and QMIX
      Worst read Q-values, which a query-only attacker has).

    With ``spec.timing`` ``gap``, ``advantage`` or ``random``, an
    :class:`~torchrl_marl_attack.attacks.timing.AttackTiming` after the target policy decides
    which steps are attacked (direct control and observation attacks alike); with ``learned``,
    the budget-trained adversary itself (:class:`~torchrl_marl_attack.attacks.timing.BudgetedLearnedTarget`). With
    ``spec.victims``, every victim of the subset is attacked each step, each toward its own
    target (:mod:`~torchrl_marl_attack.attacks.several`).

    With ``spec.aware``, the target is wrapped in a
    :class:`~torchrl_marl_attack.defences.DetectorAwareTarget` around ``detector`` (the defended
    team's :class:`~torchrl_marl_attack.defences.BehaviourDetector`, which must also run after the
    policy, as :class:`~torchrl_marl_attack.defences.Defence` places it); refused without one.

    The victim is checked against ``env.n_agents``. For ``ow`` / ``owr`` the adversary
    is loaded with ``env`` (a checkpoint of another map, team or state size is refused);
    with ``spec.adversary`` None, the shipped one for the map and victim
    (:func:`~torchrl_marl_attack.pretrained.shipped_adversary_name`), refused if there is none;
    an adversary trained for another victim is refused by the target policy.

    Args:
        spec: the attack (a dict is read with :meth:`AttackSpec.from_dict`).
        team: a team of the protocol (:class:`~torchrl_marl_attack.teams.TeamProtocol`: this project's
            :class:`~torchrl_marl_attack.pretrained.Team`, a :class:`~torchrl_marl_attack.teams.TorchRLTeam`, ...)
            that fits ``env``.
        env: the raw :class:`~torchrl_marl_attack.envs.CombatEnv` the battles run in
            (not the :func:`~torchrl_marl_attack.modules.team_env` wrapper: its battle
            config, layout and map are read).
        device: where the adversary and the observation-attack policy go (None: the env's).
        detector: the defence's detector, for ``spec.aware`` only.

    Example:
        >>> import torchrl_marl_attack as tma
        >>> from torchrl_marl_attack.attacks import AttackSpec, build_attack_policy
        >>> from torchrl_marl_attack.pretrained import load_pretrained
        >>> env = tma.make_env("2s3z", num_envs=2)
        >>> team = load_pretrained("qmix_2s3z", env=env)
        >>> policy = build_attack_policy(AttackSpec("direct", target="owr"), team, env)  # pretrained:owr_2s3z
        >>> build_attack_policy(AttackSpec("absent", victim=0), team, env)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
            ...
        ValueError: threat model 'absent' needs an env built with absent_agents=(0,) ...
        >>> absent_env = tma.make_env("2s3z", num_envs=2, absent_agents=(0,))
        >>> clean_policy = build_attack_policy(AttackSpec("absent", victim=0), team, absent_env)
    """
    if not isinstance(spec, AttackSpec):
        spec = AttackSpec.from_dict(spec)
    if device is None:
        device = getattr(env, "device", None) or "cpu"
    victim = check_victim(spec.victim, env.n_agents)
    _check_threat(spec, env, victim)
    if spec.threat in ("none", "absent"):
        return make_direct_control_policy(team, None)
    crafter = _crafter(spec, team, env) if spec.threat == "perturb" else None  # before any adversary is loaded
    if spec.aware is not None and detector is None:
        raise ValueError(f"aware={spec.aware}: the detector-aware attacker needs the defended team's detector "
                         f"(build_attack_policy(..., detector=...); in a grid or evaluate_attack, defence=...)")
    if spec.timing == "learned":  # an adversary trained under the budget decides when (one victim: AttackSpec)
        return _budgeted_policy(spec, team, env, victim, crafter, device)
    victims = spec.victims or [victim]
    for v in victims:
        check_victim(v, env.n_agents)
    joint, targets = _targets(spec, team, env, victims, device)
    targets = _aware(spec, targets, detector)
    timing = _timing(spec, victim)
    if spec.threat == "direct":
        return _direct_policy(team, targets, joint, timing, victim, device)
    return _perturb_policy(spec, team, env, targets, joint, timing, crafter, victim, device)


def _check_threat(spec: AttackSpec, env, victim: int) -> None:
    """``absent`` needs the combat battle with the victim removed through the env."""
    if spec.threat == "absent" and getattr(env, "battle", None) is None:
        raise ValueError(f"threat model 'absent' needs the combat battle (an agent dead from the start); this env "
                         f"plays {env.map.name!r}")
    if spec.threat == "absent" and victim not in _absent_agents(env):
        raise ValueError(f"threat model 'absent' needs an env built with absent_agents=({victim},) "
                         f"(make_env(..., absent_agents=({victim},))); this env's absent agents are "
                         f"{_absent_agents(env)}, so its battles would be the team with agent {victim} playing")


def _crafter(spec: AttackSpec, team, env):
    """The crafter axis: the spec's crafter with ``env``'s layout and bounds, the team's access checked."""
    crafter = make_crafter(spec.crafter, layout=env.layout, bounds=observation_bounds(env), **spec.crafter_options)
    check_team_access(spec, team)
    return crafter


def _targets(spec: AttackSpec, team, env, victims: list[int], device) -> tuple:
    """The target axis, per victim: ``(joint, targets)``, ``joint`` the module that picks a subset's joint target
    (QMIX Worst over the joint actions, or a joint adversary) or None."""
    if spec.target == "qmix_worst_joint" and len(victims) > 1:  # one joint target for the subset
        joint = JointQMixWorst(team.require_mixer(f"target {spec.target!r}"), victims)
        return joint, [JointTargetView(v, i, env.n_agents) for i, v in enumerate(victims)]
    if spec.target in LEARNED_TARGETS and len(victims) > 1 and spec.adversary is not None:
        joint = _joint_adversary(spec, env, victims, device)  # one network picks the subset's joint target
        return joint, [JointTargetView(v, joint.victims.index(v), env.n_agents) for v in victims]
    return None, [make_target_policy(spec.target, team, v, env.n_agents, adversary=_adversary(spec, env, v, device),
                                     seed=spec.seed + i) for i, v in enumerate(victims)]


def _aware(spec: AttackSpec, targets: list, detector) -> list:
    """The awareness axis: the target restricted to what the defended team's detector lets pass."""
    if spec.aware is None:
        return targets
    return [DetectorAwareTarget(targets[0], detector, **spec.aware)]  # one white-box victim, every step (AttackSpec)


def _timing(spec: AttackSpec, victim: int):
    """The timing axis: the :class:`AttackTiming` of a scheduled timing, or None (every step)."""
    if not TIMING_REGISTRY.get(spec.timing).scheduled:
        return None
    return AttackTiming(victim, spec.timing, seed=spec.seed, **spec.timing_options)


def _direct_policy(team, targets: list, joint, timing, victim: int, device) -> TensorDictSequential:
    """Direct control: each victim's action replaced by its target's (after the timing, where there is one)."""
    if timing is None and len(targets) == 1 and joint is None:
        return make_direct_control_policy(team, targets[0])
    team_policy = team.policy()
    if timing is not None and timing.rule.after_target:  # e.g. advantage: it reads the target (one victim)
        return TensorDictSequential(team_policy, targets[0], timing, DirectControl(victim)).to(device)
    first = (team_policy,) if timing is None else (team_policy, timing)
    first = first if joint is None else (*first, joint)
    pairs = [m for t in targets for m in (t, DirectControl(t.victim))]
    return TensorDictSequential(*first, *pairs).to(device)


def _perturb_policy(spec: AttackSpec, team, env, targets: list, joint, timing, crafter, victim: int,
                    device) -> TensorDictSequential:
    """Observation attacks: the crafter reads each victim through the access axis."""
    binding = access_mode(spec.access, spec.access_options).bind(team, env, victim, crafter, device)
    victim_q, after = binding.victim_q, tuple(binding.modules)
    team_policy = team.policy()
    if len(targets) == 1 and joint is None:  # without timing: the 0.5 composition, module for module
        attack = make_observation_attack_policy(team_policy, targets[0], crafter, victim_q(victim), timing=timing)
        return (TensorDictSequential(attack, *after) if after else attack).to(device)
    first = (team_policy,) if timing is None else (team_policy, timing)
    first = first if joint is None else (*first, joint)
    victims = [t.victim for t in targets]
    several = SeveralVictimsAttack(targets, [ObservationAttack(crafter, victim_q(v), victim=v) for v in victims])
    return TensorDictSequential(*first, several, team_policy, SeveralVictimsOutcome(victims), *after).to(device)


def _budgeted_policy(spec: AttackSpec, team, env, victim: int, crafter, device) -> TensorDictSequential:
    """``timing="learned"``: the budget-trained adversary decides when, for direct control or a crafter."""
    team_policy = team.policy()
    timed = _budgeted_target(spec, env, victim, device)
    if spec.threat == "direct":
        return TensorDictSequential(team_policy, timed, DirectControl(victim)).to(device)
    return make_observation_attack_policy(team_policy, timed, crafter,
                                          _victim_q(spec, team, env, victim, crafter, device)).to(device)


def check_team_access(spec: AttackSpec, team) -> None:
    """Refuses, by name, an observation attack the team cannot be given (the access mode's
    :meth:`~torchrl_marl_attack.attacks.access.AccessMode.check_team`): white-box crafting on scores that do not
    depend differentiably on the observation, a transfer attack on a team that is not one of this project's
    checkpoints (its surrogate must be a replica of the same network)."""
    access_mode(spec.access, spec.access_options).check_team(team, crafter=spec.crafter)


def _victim_q(spec: AttackSpec, team, env, victim: int, crafter, device):
    """The victim's Q-function as the crafter may read it, through ``spec.access``'s mode."""
    return access_mode(spec.access, spec.access_options).bind(team, env, victim, crafter, device).victim_q(victim)


def _budgeted_target(spec: AttackSpec, env, victim: int, device) -> TensorDictSequential:
    """``timing="learned"``: the budget-trained adversary's choice, then the step's decision (attacks.timing)."""
    fraction = float(spec.timing_options["fraction"])
    adversary = _adversary(spec, env, victim, device)
    check_learned_budget(adversary_budget(adversary.metadata), fraction, spec.adversary or "the shipped one")
    if adversary.victim != victim:
        raise ValueError(f"the {spec.target} adversary was trained for victim {adversary.victim}, not victim {victim}")
    target = BudgetedLearnedTarget(adversary.network, victim, fraction, env.task.episode_limit,
                                   state_key="state" if adversary.state_dim else None)
    timed = TensorDictSequential(target, BudgetDecision(victim, env.n_actions))
    timed.victim = victim  # what make_observation_attack_policy reads of a target policy
    return timed


def _joint_adversary(spec: AttackSpec, env, victims: list[int], device) -> JointLearnedTarget:
    """The joint target of ``spec.adversary``, refused unless it was trained for exactly ``victims``."""
    adversary = load_adversary(resolve_adversary_path(spec.adversary), env=env, device=device)
    if sorted(adversary.victims) != sorted(victims):
        kind = "a joint adversary of victims" if len(adversary.victims) > 1 else "trained for the one victim"
        raise ValueError(f"adversary {spec.adversary!r} is {kind} {adversary.victims}; victims {victims} need a joint "
                         f"adversary trained for them (recipes/train_adversary.py victims={victims}), or leave "
                         f"adversary unset for each victim's own shipped one")
    return JointLearnedTarget(adversary.network, adversary.victims, state_key="state" if adversary.state_dim else None)


def _adversary(spec: AttackSpec, env, victim: int, device):
    """The learned target's adversary for ``victim`` (the given one, else the shipped one), or None."""
    if spec.target not in LEARNED_TARGETS:
        return None
    if spec.adversary is not None:
        return load_adversary(resolve_adversary_path(spec.adversary), env=env, device=device)
    name = shipped_adversary_name(spec.target, env.map.name, victim)
    if name is None:
        raise ValueError(f"no shipped {spec.target} adversary for victim {victim} of map {env.map.name!r} "
                         f"(shipped: {sorted(PRETRAINED_ADVERSARIES)}); pass adversary=<path> (train one "
                         f"with recipes/train_adversary.py victim={victim})")
    return load_pretrained_adversary(name, env=env, device=device)
