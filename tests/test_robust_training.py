"""Adversarial team training: every agent a potential adversary, the forced-action target, ATLA phases."""

from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.envs.utils import step_mdp

import torchrl_marl_attack as tma
from torchrl_marl_attack.defences import FORCED_KEY, TrainingAttack, make_training_attack
from torchrl_marl_attack.modules import AgentQNetwork, make_mixer
from torchrl_marl_attack.objectives import RecurrentQMixerLoss

ROOT = Path(__file__).resolve().parents[1]


def _step(B, A, n, is_init, seed=0):
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(B, A, n, generator=g) < 0.7
    mask[..., 0] = True
    return TensorDict({"agents": {"action": torch.zeros(B, A, dtype=torch.long),
                                  "action_value": torch.randn(B, A, n, generator=g), "action_mask": mask},
                       "is_init": torch.full((B, 1), is_init)}, [B])


def test_one_agent_per_attacked_battle_for_the_whole_battle_and_a_new_draw_at_the_next():
    attack = TrainingAttack(n_agents=5, p=0.5, mix={"lw": 1.0}, seed=3)
    td = attack(_step(400, 5, 6, True))
    forced = td[FORCED_KEY].clone()
    assert (forced.sum(-1) <= 1).all()
    assert 0.4 < forced.any(-1).float().mean() < 0.6  # p = 0.5 of the battles
    assert set(forced.nonzero()[:, 1].tolist()) == set(range(5))  # every agent a potential adversary
    q, mask = td["agents", "action_value"], td["agents", "action_mask"]
    lw = q.masked_fill(~mask, torch.inf).argmin(-1)
    assert torch.equal(td["agents", "action"][forced], lw[forced])  # the forced agent plays Local Worst
    assert (td["agents", "action"][~forced] == 0).all()  # the others keep their own actions
    for t in range(3):  # the same victims while the battles go on
        nxt = step_mdp(td)
        nxt.update(_step(400, 5, 6, False, seed=t + 1))
        td = attack(nxt)
        assert torch.equal(td[FORCED_KEY], forced)
    nxt = step_mdp(td)
    nxt.update(_step(400, 5, 6, True, seed=9))
    assert not torch.equal(attack(nxt)[FORCED_KEY], forced)  # new battles, new draws


def test_p_zero_attacks_nothing():
    td = TrainingAttack(n_agents=3, p=0.0, mix={"random": 1.0})(_step(64, 3, 4, True))
    assert not td[FORCED_KEY].any() and (td["agents", "action"] == 0).all()


def test_learned_adversaries_for_every_agent_and_the_shipped_ones_by_default():
    env = tma.make_env("2s3z", num_envs=2)
    attack = make_training_attack({"p": 1.0, "mix": {"owr": 1.0}}, env)
    assert [t.victim for t in attack.learned] == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match=r"no shipped ow adversary for agent 1 of map '2s3z'"):
        make_training_attack({"p": 1.0, "mix": {"ow": 1.0}}, env)
    with pytest.raises(ValueError, match="adversaries for agents \\[7\\] outside the team of 5"):
        make_training_attack({"p": 1.0, "mix": {"owr": 1.0}, "adversaries": {7: "x"}}, env)
    with pytest.raises(ValueError, match="unknown adversarial-training option\\(s\\) \\['q'\\]"):
        make_training_attack({"p": 1.0, "mix": {"lw": 1.0}, "q": 1}, env)
    three = tma.make_env("3m", num_envs=2)
    with pytest.raises(ValueError, match="was trained on map '2s3z'"):  # another map's adversary
        make_training_attack({"p": 1.0, "mix": {"owr": 1.0},
                              "adversaries": {a: "pretrained:owr_2s3z" for a in range(3)}}, three)


def _batch(B=4, T=6, A=2, n=3, D=5, S=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    agents = lambda: {"observation": torch.randn(B, T, A, D, generator=g),  # noqa: E731
                      "action_mask": torch.ones(B, T, A, n, dtype=torch.bool)}
    return TensorDict({"agents": {**agents(), "action": torch.randint(n, (B, T, A), generator=g)},
                       "state": torch.randn(B, T, S, generator=g),
                       ("collector", "mask"): torch.ones(B, T, dtype=torch.bool),
                       "next": {"agents": agents(), "state": torch.randn(B, T, S, generator=g),
                                "reward": torch.rand(B, T, 1, generator=g),
                                "terminated": torch.zeros(B, T, 1, dtype=torch.bool)}}, [B, T])


@pytest.mark.parametrize("double_q", [True, False])
def test_a_forced_agent_is_valued_by_the_action_it_was_forced_into_next(double_q):
    from torchrl.objectives import ValueEstimators

    torch.manual_seed(0)
    net = AgentQNetwork(obs_dim=5, n_actions=3, n_agents=2, recurrent=False)
    loss = RecurrentQMixerLoss(net, make_mixer("vdn", n_agents=2, state_dim=4), double_q=double_q)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.5)
    batch = _batch()
    plain = loss(batch)["td_target"]
    none_forced = batch.clone()
    none_forced.set(FORCED_KEY, torch.zeros(4, 6, 2, dtype=torch.bool))
    assert torch.equal(loss(none_forced)["td_target"], plain)  # no forced agent: the usual target
    forced = batch.clone()
    f = torch.zeros(4, 6, 2, dtype=torch.bool)
    f[:, :, 1] = True  # agent 1 under direct control in every step
    forced.set(FORCED_KEY, f)
    # by hand (VDN, an MLP): y_t = r_t + gamma * (max_u Q'_0(o_{t+1}, u) + Q'_1(o_{t+1}, u_1 at t+1))
    with torch.no_grad():
        obs_all = torch.cat([batch["agents", "observation"][:, :1], batch["next", "agents", "observation"]], 1)
        q = net.unroll(obs_all)[:, 1:]  # target = online at start (a fresh copy)
        taken = torch.cat([batch["agents", "action"][:, 1:], batch["agents", "action"][:, -1:]], 1)
        q1 = q[..., 1, :].gather(-1, taken[..., 1:2]).squeeze(-1)
        q1[:, -1] = q[:, -1, 1].max(-1).values  # the last step: no next action, the greedy one
        y = batch["next", "reward"].squeeze(-1) + 0.5 * (q[..., 0, :].max(-1).values + q1)
    assert torch.allclose(loss(forced)["td_target"], y.mean(), atol=1e-6)
    assert not torch.allclose(loss(forced)["td_target"], plain)


def _robust_cfg(tmp_path, overrides=()):
    from torchrl_marl_attack.experiments import compose_config

    return compose_config(ROOT / "recipes" / "config", "train_robust_team",
                          [f"output_dir={tmp_path / 'out'}", "threads=1", *overrides])


@pytest.mark.parametrize("override, message", [
    ("adversarial.p=1.5", r"p \(the probability that a training battle is attacked\) must be in \[0, 1\], got 1.5"),
    ("+adversarial.mix.djsma=1", r"unknown attack 'djsma' in the training mix; choose from \['random', 'lw', 'ow', 'owr'\]"),
    ("atla.phases=0", "atla.phases must be an integer >= 1, got 0"),
])
def test_train_robust_team_refuses_bad_settings_before_anything(tmp_path, override, message):
    from torchrl_marl_attack.training import train_robust_team

    with pytest.raises(ValueError, match=message):
        train_robust_team(_robust_cfg(tmp_path, [override]))
    assert not (tmp_path / "out").exists()


def test_two_atla_phases_train_the_team_then_every_agent_s_adversary_then_the_team_again(tmp_path):
    """The whole loop on a tiny budget: phases, warm starts, resume (a second call trains nothing)."""
    from torchrl_marl_attack.experiments import compose_config
    from torchrl_marl_attack.pretrained import read_adversary_metadata, read_metadata
    from torchrl_marl_attack.training import train_robust_team

    cfg = _robust_cfg(tmp_path, ["env.num_envs=4", "env.rollout_length=20", "atla.team_steps=160",
                                 "atla.adversary_steps=80", "eval.interval=160", "eval.episodes=2",
                                 "buffer.warmup_episodes=1", "buffer.batch_episodes=1"])
    adv_cfg = compose_config(ROOT / "recipes" / "config", "train_adversary",
                             list(cfg.atla.adversary_overrides) + ["env.num_envs=4", "eval.episodes=2",
                                                                   "eval.interval=80", "buffer.warmup=40"])
    result = train_robust_team(cfg, adv_cfg)
    out = tmp_path / "out"
    assert result["team"] == str(out / "phase1" / "team" / "final.safetensors")
    assert read_metadata(out / "phase1" / "team" / "final.safetensors")["config"]["init_from"] == \
        str(out / "phase0" / "team" / "final.safetensors")
    for agent in range(5):  # every agent's adversary retrained against the phase-0 team, from the shipped one
        meta = read_adversary_metadata(out / "phase0" / f"adversary_{agent}" / "final.safetensors")
        assert meta["victim"] == agent and meta["team"] == str(out / "phase0" / "team" / "final.safetensors")
    phase1 = read_metadata(out / "phase1" / "team" / "final.safetensors")["config"]["adversarial"]["adversaries"]
    assert phase1 == {str(a): str(out / "phase0" / f"adversary_{a}" / "final.safetensors") for a in range(5)}
    stamp = (out / "phase1" / "team" / "final.safetensors").stat().st_mtime_ns
    train_robust_team(cfg, adv_cfg)  # resume: everything is there
    assert (out / "phase1" / "team" / "final.safetensors").stat().st_mtime_ns == stamp
    assert "attacked_win_rate" in OmegaConf.to_container(
        OmegaConf.load(out / "phase1" / "team" / "evaluations.json"))[0]
