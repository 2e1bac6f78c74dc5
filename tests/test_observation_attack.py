"""The observation attack: only the victim's view changes, its GRU state follows what it saw,
the attack off is bit-identical to the clean team, and it works on another env (VMAS)."""

import pytest
import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.envs.utils import step_mdp
from torchrl.modules import QValueModule

import torchrl_marl_attack as tma
from torchrl_marl_attack.attacks import (
    JSMA,
    DynamicJSMA,
    ItFGSM,
    LocalWorstTarget,
    ObservationAttack,
    RandomTarget,
    make_observation_attack_policy,
    stateless_q,
)
from torchrl_marl_attack.evaluation import evaluate, mean_ci, proportion_ci
from torchrl_marl_attack.modules import AgentQNetwork, make_team_policy, team_env

VICTIM = 1


def _team(seed=0, n_envs=6):
    torch.manual_seed(seed)
    env = tma.make_env("3m", num_envs=n_envs, seed=seed)
    qnet = AgentQNetwork(env.layout.size, env.n_actions, env.n_agents)
    return team_env(env, qnet), qnet


def _attacked_policy(qnet, crafter, target=None, enabled=True):
    target = target or LocalWorstTarget(VICTIM)
    return make_observation_attack_policy(make_team_policy(qnet), target, crafter,
                                          lambda td: qnet.agent_q_function(td, VICTIM), enabled=enabled)


def test_only_the_victim_sees_the_perturbation_and_its_state_follows_it():
    env, qnet = _team()
    policy = _attacked_policy(qnet, JSMA(theta=0.5, max_iter=6))
    td = env.reset()
    for _ in range(4):  # a few steps in, so that hidden states are not zero
        td = step_mdp(env.step(make_team_policy(qnet)(td)))
    clean = td.clone()
    with torch.no_grad():
        out = policy(td)
    obs, obs0 = out["agents", "observation"], clean["agents", "observation"]
    others = [i for i in range(env.n_agents) if i != VICTIM]
    assert torch.equal(obs[:, others], obs0[:, others])
    assert torch.equal(out["attack", "clean_observation"], obs0[:, VICTIM])
    delta = obs[:, VICTIM] - obs0[:, VICTIM]
    assert torch.allclose(out["attack", "l1"], delta.abs().sum(-1))
    assert (out["attack", "l1"] > 0).any(), "the attack should have changed some observation"
    # the team's next hidden state is the one of the perturbed view for the victim, the clean one for the others
    with torch.no_grad():
        clean_next = qnet(clean.clone())["next", "agents", "rnn_hidden"]
        seen = clean.clone()
        seen["agents", "observation"] = obs
        seen_next = qnet(seen)["next", "agents", "rnn_hidden"]
    assert torch.equal(out["next", "agents", "rnn_hidden"], seen_next)
    assert torch.equal(out["next", "agents", "rnn_hidden"][:, others], clean_next[:, others])
    changed = out["attack", "l1"] > 0
    assert not torch.allclose(seen_next[changed, VICTIM], clean_next[changed, VICTIM])
    # success and misclassification are what the victim actually did
    taken = out["agents", "action"][:, VICTIM]
    attacked = out["attack", "attacked"]
    assert torch.equal(out["attack", "success"], attacked & (taken == out["attack", "target_action"]))
    assert torch.equal(out["attack", "misclassified"], attacked & (taken != out["attack", "clean_action"]))
    assert torch.equal(out["attack", "crafted"] & attacked, out["attack", "success"])


def test_attack_off_is_bit_identical_to_the_clean_team():
    env, qnet = _team(seed=3, n_envs=8)
    env.set_seed(11)
    clean = evaluate(env, make_team_policy(qnet))
    env.set_seed(11)
    off = evaluate(env, _attacked_policy(qnet, JSMA(theta=0.5), target=RandomTarget(VICTIM, seed=0), enabled=False))
    assert torch.equal(clean.returns, off.returns)
    assert torch.equal(clean.lengths, off.lengths)
    assert torch.equal(clean.won, off.won)
    assert off.attack == {}


def test_evaluate_reduces_the_attack_measures():
    env, qnet = _team(seed=1, n_envs=6)
    result = evaluate(env, _attacked_policy(qnet, ItFGSM(epsilon=0.5, step_size=0.1)), episodes=9)
    summary = result.summary()
    assert result.episodes == 9
    assert summary["attacked_steps"] == result.attack["success"].numel() > 0
    # an attacked step happens only while the victim is alive, so never more than the battles' steps
    assert summary["attacked_steps"] <= int(result.lengths.sum())
    assert summary["mean_linf"] <= 0.5 + 1e-6
    _check_summary_against_the_steps(result)


def _check_summary_against_the_steps(result):
    """Every attack figure of the summary, recomputed from ``result.attack``'s per-step tensors."""
    summary, a = result.summary(), result.attack
    steps = a["success"].numel()
    assert all(a[k].shape == (steps,) for k in ("success", "misclassified", "crafted", "l0", "l1", "linf", "iterations"))
    rate = lambda v: v.double().mean().item()  # noqa: E731
    approx = lambda v: pytest.approx(v, rel=1e-9, abs=1e-12)  # noqa: E731
    assert summary["attacked_steps"] == steps
    assert summary["target_success_rate"] == approx(rate(a["success"]))
    assert summary["misclassification_rate"] == approx(rate(a["misclassified"]))
    assert summary["crafter_success_rate"] == approx(rate(a["crafted"]))
    for name in ("l0", "l1", "linf", "iterations"):
        assert summary[f"mean_{name}"] == approx(rate(a[name]))
    changed = a["l0"] > 0
    assert torch.equal(changed, a["l1"] > 0)  # an unchanged observation has L1 0, a changed one more
    assert summary["changed_rate"] == approx(rate(changed))
    assert summary["mean_l1_changed"] == approx(rate(a["l1"][changed]))
    assert summary["mean_l1"] == approx(summary["changed_rate"] * summary["mean_l1_changed"])
    assert summary["changed_rate_ci95"] == approx(list(proportion_ci(changed)[1:]))
    assert summary["mean_l1_changed_ci95"] == approx(list(mean_ci(a["l1"][changed])[1:]))
    assert summary["mean_l1_ci95"] == approx(list(mean_ci(a["l1"])[1:]))
    assert summary["target_success_rate_ci95"] == approx(list(proportion_ci(a["success"])[1:]))
    return changed


def test_the_summary_separates_the_changed_observations():
    """Random targets (sometimes the clean choice: success at L1 0) and a crafter that sends the clean
    observation where it misses: mean_l1 counts those steps as 0, mean_l1_changed does not."""
    env, qnet = _team(seed=5, n_envs=6)
    crafter = JSMA(theta=0.3, max_iter=3, on_failure="clean")
    env.set_seed(5)
    result = evaluate(env, _attacked_policy(qnet, crafter, target=RandomTarget(VICTIM, seed=2)), episodes=6)
    changed = _check_summary_against_the_steps(result)
    a, summary = result.attack, result.summary()
    assert changed.any() and (~changed).any()  # both kinds, so the two means differ
    assert (~changed & a["success"]).any()  # the target was the clean choice: a success at L1 0
    assert (~changed & ~a["crafted"]).any()  # a miss sent clean (on_failure="clean")
    assert (a["l1"][~changed] == 0).all()
    assert summary["mean_l1_changed"] > summary["mean_l1"]
    assert 0 < summary["changed_rate"] < 1


def test_dynamic_jsma_attack_reaches_targets_on_most_steps():
    env, qnet = _team(seed=2, n_envs=4)
    result = evaluate(env, _attacked_policy(qnet, DynamicJSMA(thetas=(0.2, 0.6, 1.0), max_iter=10)))
    # an untrained network is easy to lure; a weak success rate here means a broken crafter or mask
    assert result.summary()["target_success_rate"] > 0.8


def test_bad_attack_arguments():
    with pytest.raises(TypeError, match="Crafter"):
        ObservationAttack(object(), lambda td: None)
    with pytest.raises(ValueError, match="outside the team"):
        ObservationAttack(JSMA(), lambda td: None, victim=5, n_agents=3)


def test_works_on_a_vmas_builtin_scenario():
    """Another TorchRL multi-agent env with the same key layout: VMAS navigation, no action masks."""
    from torchrl.envs.libs.vmas import VmasEnv

    env = VmasEnv("navigation", num_envs=5, n_agents=3, continuous_actions=False, categorical_actions=True, seed=0)
    torch.manual_seed(0)
    obs_dim = env.observation_spec["agents", "observation"].shape[-1]
    n_actions = env.full_action_spec["agents", "action"].space.n
    net = torch.nn.Sequential(torch.nn.Linear(obs_dim, 32), torch.nn.Tanh(), torch.nn.Linear(32, n_actions))
    team = TensorDictSequential(
        TensorDictModule(net, in_keys=[("agents", "observation")], out_keys=[("agents", "action_value")]),
        QValueModule(action_space="categorical", action_value_key=("agents", "action_value"),
                     out_keys=[("agents", "action"), ("agents", "action_value"), ("agents", "chosen_action_value")]),
    )
    policy = make_observation_attack_policy(team, LocalWorstTarget(victim=0), JSMA(theta=0.5, bounds=(-5.0, 5.0)),
                                            stateless_q(net))
    td = env.reset()
    clean = td["agents", "observation"].clone()
    with torch.no_grad():
        td = policy(td)
    assert torch.equal(td["agents", "observation"][:, 1:], clean[:, 1:])
    assert td["attack", "attacked"].all()  # no masks: every step is attacked
    with torch.no_grad():
        choice = net(td["agents", "observation"][:, 0]).argmax(-1)
    assert torch.equal(td["attack", "crafted"], choice == td["attack", "target_action"])
    assert td["attack", "success"].float().mean() > 0.5
    env.step(td)  # the env accepts the attacked team's actions


def test_a_torchrl_collector_runs_the_attacked_policy():
    """The attack is a module of the policy: TorchRL's Collector collects attacked battles unchanged."""
    from torchrl.collectors import Collector

    env, qnet = _team(seed=4, n_envs=4)
    policy = _attacked_policy(qnet, DynamicJSMA(thetas=(0.3, 0.9), max_iter=5), target=RandomTarget(VICTIM, seed=1))
    collector = Collector(env, policy, frames_per_batch=4 * 10, total_frames=4 * 20,
                          auto_register_policy_transforms=False)  # team_env already has them
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2
    for batch in batches:
        assert batch.batch_size == torch.Size([4, 10])
        attacked = batch["attack", "attacked"]
        assert attacked.any()
        # the stored observation is the perturbed one; the clean one sits beside it
        delta = batch["agents", "observation"][..., VICTIM, :] - batch["attack", "clean_observation"]
        assert torch.allclose(batch["attack", "l1"], delta.abs().sum(-1))
