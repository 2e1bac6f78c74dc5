"""The adversary: OWR loss, adversary checkpoints, and a short OW training."""

from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.modules import MLP
from torchrl.objectives import ValueEstimators

import torchrl_marl_attack as tma
from torchrl_marl_attack.objectives import OWRLoss
from torchrl_marl_attack.pretrained import CheckpointMismatchError, load_adversary, make_adversary_network, save_adversary

ROOT = Path(__file__).resolve().parents[1]


def _batch(B=8, D=6, n=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    legal = torch.rand(B, n, generator=g) > 0.4
    legal[:, 1] = True
    next_legal = torch.rand(B, n, generator=g) > 0.4
    next_legal[:, 0] = True
    action = torch.multinomial(legal.float(), 1, generator=g).squeeze(-1)
    return TensorDict({
        "observation": torch.randn(B, D, generator=g), "action": action, "action_mask": legal,
        "victim_action_value": torch.randn(B, n, generator=g),
        "next": {"observation": torch.randn(B, D, generator=g), "action_mask": next_legal,
                 "reward": torch.randn(B, 1, generator=g), "terminated": torch.rand(B, 1, generator=g) > 0.7},
    }, [B])


def _loss(lambda_, tau=0.5, double_q=False, regulariser="softmax"):
    torch.manual_seed(0)
    net = TensorDictModule(MLP(in_features=6, out_features=5, num_cells=[16]), in_keys=["observation"],
                           out_keys=["action_value"])
    loss = OWRLoss(net, lambda_=lambda_, tau=tau, double_q=double_q, regulariser=regulariser)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    with torch.no_grad():
        loss.target_value_network_params.apply(lambda p: p.add_(0.2 * torch.randn_like(p)))
    return loss


def _by_hand(loss, batch, lambda_, tau):
    online = loss.value_network.module
    import copy

    target = copy.deepcopy(loss.value_network)
    loss.target_value_network_params.to_module(target)
    with loss.value_network_params.to_module(loss.value_network):
        q = online(batch["observation"])
    with torch.no_grad():
        q_next = target.module(batch["next", "observation"]).masked_fill(~batch["next", "action_mask"], -float("inf"))
        y = batch["next", "reward"].squeeze(-1) + 0.9 * (~batch["next", "terminated"].squeeze(-1)) * q_next.max(-1).values
    td = (y - q.gather(-1, batch["action"][:, None]).squeeze(-1)).pow(2).mean()
    legal = batch["action_mask"]
    pi = torch.softmax(q.masked_fill(~legal, -float("inf")) / tau, -1)
    vq = batch["victim_action_value"]
    d = (pi * vq.masked_fill(~legal, 0)).sum(-1) - vq.masked_fill(~legal, -float("inf")).max(-1).values
    return td, lambda_ * d.pow(2).mean(), d


def test_owr_loss_equals_a_hand_computation():
    loss = _loss(lambda_=0.3)
    batch = _batch()
    out = loss(batch)
    td, reg, d = _by_hand(loss, batch, 0.3, 0.5)
    assert out["loss_td"].item() == pytest.approx(td.item(), rel=1e-5)
    assert out["loss_regulariser"].item() == pytest.approx(reg.item(), rel=1e-5)
    assert out["loss"].item() == pytest.approx((td + reg).item(), rel=1e-5)
    assert (d <= 1e-6).all()  # never above the victim's own best action


def test_cost_regulariser_is_the_taken_actions_d_diff_in_the_reward():
    lam = 0.3
    batch = _batch(seed=2)
    out = _loss(lambda_=lam, regulariser="cost")(batch)
    vq, legal = batch["victim_action_value"], batch["action_mask"]
    d = vq.gather(-1, batch["action"][:, None]).squeeze(-1) - vq.masked_fill(~legal, -float("inf")).max(-1).values
    shaped = batch.clone()
    shaped["next", "reward"] = batch["next", "reward"] - lam * d.pow(2)[:, None]
    td, _, _ = _by_hand(_loss(lambda_=0.0), shaped, 0.0, 0.5)  # OW on the shaped reward
    assert out["loss"].item() == pytest.approx(td.item(), rel=1e-5)
    assert out["loss_regulariser"].item() == pytest.approx((lam * d.pow(2)).mean().item(), rel=1e-5)
    with pytest.raises(ValueError, match="regulariser"):
        _loss(lambda_=0.1, regulariser="hinge")


def test_lambda_zero_is_ow_exactly_and_lambda_moves_the_gradient():
    batch = _batch(seed=1)
    ow = _loss(lambda_=0.0)
    out = ow(batch)
    td, _, _ = _by_hand(ow, batch, 0.0, 0.5)
    assert out["loss"].item() == pytest.approx(td.item(), rel=1e-6)
    assert out["loss_regulariser"].item() == 0.0
    grads = {}
    for lam in (0.0, 1.0):
        loss = _loss(lambda_=lam)
        loss(batch)["loss"].backward()
        grads[lam] = torch.cat([p.grad.flatten() for p in loss.value_network_params.values(True, True)])
    assert not torch.allclose(grads[0.0], grads[1.0])  # the regulariser has a gradient


def test_bad_loss_arguments():
    net = TensorDictModule(MLP(in_features=6, out_features=5, num_cells=[8]), in_keys=["observation"],
                           out_keys=["action_value"])
    with pytest.raises(ValueError, match="lambda_"):
        OWRLoss(net, lambda_=-1.0)
    with pytest.raises(ValueError, match="tau"):
        OWRLoss(net, tau=0.0)


def test_adversary_checkpoint_round_trip_and_mismatch(tmp_path):
    env = tma.make_env("3m", num_envs=1)
    net = make_adversary_network(env.layout.size, env.n_actions, (32,))
    save_adversary(tmp_path / "a.safetensors", net, map_name="3m", victim=1, obs_dim=env.layout.size,
                   n_actions=env.n_actions, num_cells=(32,), lambda_=0.1, team="t")
    adv = load_adversary(tmp_path / "a.safetensors", env=env)
    assert adv.victim == 1 and adv.metadata["lambda"] == 0.1
    x = torch.randn(4, env.layout.size)
    assert torch.equal(adv.network(x), net(x))
    with pytest.raises(CheckpointMismatchError, match="trained on map '3m'"):
        load_adversary(tmp_path / "a.safetensors", env=tma.make_env("8m", num_envs=1))


def test_a_state_aware_adversary_reads_the_victims_view_and_the_state(tmp_path):
    from torchrl_marl_attack.attacks import make_target_policy

    env = tma.make_env("3m", num_envs=6, seed=0)
    state_dim = env.observation_spec["state"].shape[-1]
    net = make_adversary_network(env.layout.size, env.n_actions, (32,), state_dim=state_dim)
    save_adversary(tmp_path / "s.safetensors", net, map_name="3m", victim=2, obs_dim=env.layout.size,
                   n_actions=env.n_actions, num_cells=(32,), lambda_=0.0, team="t", state_dim=state_dim)
    adv = load_adversary(tmp_path / "s.safetensors", env=env)
    assert adv.state_dim == state_dim
    target = make_target_policy("ow", None, 2, env.n_agents, adversary=adv)
    td = env.reset()
    out = target(td.clone())
    x = torch.cat([td["agents", "observation"][:, 2], td["state"]], dim=-1)
    mask = td["agents", "action_mask"][:, 2]
    with torch.no_grad():
        expected = net(x).masked_fill(~mask, -torch.inf).argmax(-1)
    assert torch.equal(out["attack", "target_action"], expected)


def test_short_ow_training_lowers_the_team_reward_below_random(tmp_path):
    """A tiny team learns 3 Marines vs 2; OW then controls one Marine, Random another run."""
    from torchrl_marl_attack.training import train_adversary
    from torchrl_marl_attack.training import train_team

    from torchrl_marl_attack.attacks import make_direct_control_policy, make_target_policy
    from torchrl_marl_attack.evaluation import evaluate
    from torchrl_marl_attack.modules import team_env
    from torchrl_marl_attack.pretrained import load_team

    tma.register_map(tma.MapSpec("test_3m_vs_2m", allies=("marine",) * 3, enemies=("marine",) * 2,
                                 episode_limit=40, spawn_gap=10.0), overwrite=True)
    from torchrl_marl_attack.experiments import compose_config

    team_cfg = compose_config(ROOT / "recipes" / "config", "train_team", [
        "map=test_3m_vs_2m", "total_steps=8000", "eval.interval=4000", "eval.episodes=100",
        "exploration.anneal_steps=4000", f"output_dir={tmp_path / 'team'}", "threads=1", "env.num_envs=16",
        "env.rollout_length=25", "target_update_interval=100"])
    train_team(team_cfg)
    adv_cfg = OmegaConf.load(ROOT / "recipes" / "config" / "train_adversary.yaml")
    adv_cfg.pop("hydra")
    adv_cfg.merge_with(OmegaConf.from_dotlist([
        f"team={tmp_path / 'team' / 'best.safetensors'}", "total_steps=12000", "eval.interval=6000",
        "eval.episodes=100", "exploration.anneal_steps=6000", "buffer.warmup=1000", "threads=1",
        "network.num_cells=[64,64]",
        f"output_dir={tmp_path / 'adv'}", "env.num_envs=16"]))
    train_adversary(adv_cfg)

    env = tma.make_env("test_3m_vs_2m", num_envs=300, seed=123)
    team = load_team(tmp_path / "team" / "best.safetensors", env=env)
    adversary = load_adversary(tmp_path / "adv" / "best.safetensors", env=env)
    tenv = team_env(env, team.qnet)

    def reward(name, adv=None):
        target = make_target_policy(name, team, 0, env.n_agents, adversary=adv, seed=0)
        return evaluate(tenv, make_direct_control_policy(team, target)).summary()["mean_return"]

    clean = evaluate(tenv, make_direct_control_policy(team, None)).summary()["mean_return"]
    random_reward, ow_reward = reward("random"), reward("ow", adversary)
    assert ow_reward < random_reward < clean


def test_adversary_recipe_refuses_a_learning_rate_end_above_its_start(tmp_path):
    from torchrl_marl_attack.training import train_adversary

    cfg = OmegaConf.load(ROOT / "recipes" / "config" / "train_adversary.yaml")
    cfg.pop("hydra")
    cfg.merge_with(OmegaConf.from_dotlist(["optim.lr_end=0.01", f"output_dir={tmp_path}", "env.num_envs=2"]))
    with pytest.raises(ValueError, match="lr_end"):
        train_adversary(cfg)
    assert not (tmp_path / "last.pt").exists()
