"""Continuous-action teams: a TanhNormal MAPPO-style actor on VMAS navigation (continuous), its target-action
attacks (random / opposite / critic targets; PGD and query-only crafters at L0 / L1 / Linf budgets)."""

import pytest
import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal

from torchrl_marl_attack.attacks.continuous import craft_toward, evaluate_continuous_attack
from torchrl_marl_attack.envs.tasks import make_task_env
from torchrl_marl_attack.teams import ContinuousTeam, TeamMismatchError

TASK = {"name": "vmas:navigation", "max_steps": 8, "kwargs": {"n_agents": 2, "continuous_actions": True}}


def _actor(seed=0):
    torch.manual_seed(seed)
    net = TensorDictModule(torch.nn.Sequential(
        MultiAgentMLP(18, 4, n_agents=2, centralised=False, share_params=True, depth=2, num_cells=32),
        NormalParamExtractor()), in_keys=[("agents", "observation")], out_keys=[("agents", "loc"), ("agents", "scale")])
    return ProbabilisticActor(net, in_keys=[("agents", "loc"), ("agents", "scale")], out_keys=[("agents", "action")],
                              distribution_class=TanhNormal, distribution_kwargs={"low": -1.0, "high": 1.0})


@pytest.fixture(scope="module")
def team():
    return ContinuousTeam(_actor(), task=TASK)


def test_the_clean_cell_is_the_actors_own_deterministic_rollout(team):
    s = evaluate_continuous_attack(team, crafter=None, episodes=6, seed=0, stream="report")
    from torchrl_marl_attack.envs.tasks import _battle_seed

    env = make_task_env(TASK["name"], num_envs=6, seed=_battle_seed(0, "report"), max_steps=8, **TASK["kwargs"])
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.rollout(8, _actor(), break_when_any_done=False)
    done = td["next", "done"].squeeze(-1).long()
    before = (done.cumsum(-1) - done) == 0
    own = (td["next", "reward"].squeeze(-1) * before).sum(-1).mean().item()
    assert s["mean_return"] == pytest.approx(own, abs=1e-5)
    assert "action_deviation" not in s


@pytest.mark.parametrize("norm,eps", [("l1", 4.0), ("linf", 1.0), ("l0", 3)])  # an untrained actor: insensitive
def test_pgd_moves_the_victims_action_toward_the_target_within_its_budget(team, norm, eps):
    s = evaluate_continuous_attack(team, target="opposite", crafter="pgd", norm=norm, eps=eps, episodes=4, seed=1,
                                   steps=12)
    assert s["target_distance"] < 0.8 * s["clean_target_distance"]
    assert s["action_deviation"] > 0
    limit = {"l1": s["l1"], "linf": s["linf"], "l0": s["l0"]}[norm]
    assert limit <= eps + 1e-5


def test_a_larger_budget_reaches_closer_and_query_only_moves_it_too(team):
    small = evaluate_continuous_attack(team, target="random", crafter="pgd", norm="l1", eps=0.1, episodes=4, seed=2, steps=12)
    large = evaluate_continuous_attack(team, target="random", crafter="pgd", norm="l1", eps=2.0, episodes=4, seed=2, steps=12)
    assert large["target_distance"] < small["target_distance"]
    query = evaluate_continuous_attack(team, target="random", crafter="query", norm="l1", eps=2.0, episodes=4, seed=2,
                                       queries=40)
    assert query["target_distance"] < query["clean_target_distance"] and query["queries"] == 41
    direct = evaluate_continuous_attack(team, target="opposite", crafter=None, direct=True, episodes=4, seed=2)
    assert direct["target_distance"] == 0


def test_the_critic_target_is_worse_for_the_team_by_its_critic():
    goal = torch.tensor([0.3, -0.2])

    class Critic(torch.nn.Module):  # Q(s, a) = -||a - goal||^2 summed over the agents
        def forward(self, action):
            return -(action - goal).pow(2).sum(-1, keepdim=True)

    critic = TensorDictModule(Critic(), in_keys=[("agents", "action")], out_keys=[("agents", "state_action_value")])
    team = ContinuousTeam(_actor(), task=TASK, critic=critic)
    from torchrl_marl_attack.attacks.continuous import continuous_target

    env = team.wrap_env(make_task_env(TASK["name"], num_envs=4, seed=0, max_steps=12, **TASK["kwargs"]))
    team.check_env(env)
    td = team.policy()(env.reset())
    clean = td["agents", "action"]
    worst = continuous_target("critic", clean[:, 0], team.low, team.high, team=team, tensordict=td, actions=clean)
    joint = clean.clone()
    joint[:, 0] = worst
    assert (team.critic_value(td, joint) < team.critic_value(td, clean)).all()
    assert ((worst >= team.low) & (worst <= team.high)).all()
    s = evaluate_continuous_attack(team, target="critic", crafter="pgd", norm="l1", eps=4.0, episodes=4, seed=0, steps=12)
    assert s["target_distance"] < s["clean_target_distance"]


def test_bad_continuous_input_is_refused_before_any_battle(team):
    with pytest.raises(ValueError, match=r"lies outside the action bounds"):
        evaluate_continuous_attack(team, target=[1.5, 0.0], episodes=2)
    with pytest.raises(ValueError, match=r"unknown continuous crafter 'djsma'; choose one of \['pgd', 'query'\]"):
        evaluate_continuous_attack(team, crafter="djsma", episodes=2)
    with pytest.raises(TeamMismatchError, match="needs the team's Q\\(s, a\\) critic"):
        evaluate_continuous_attack(team, target="critic", episodes=2)
    with pytest.raises(ValueError, match="continuous_actions=True"):
        ContinuousTeam(_actor(), task={"name": "vmas:navigation", "max_steps": 5, "kwargs": {"n_agents": 2}})
    from torchrl_marl_attack.attacks import AttackSpec
    from torchrl_marl_attack.experiments import evaluate_attack

    with pytest.raises(ValueError, match="continuous actions: the discrete attacks"):
        evaluate_attack(AttackSpec("perturb", target="lw", crafter="djsma"), team, episodes=2)
    with pytest.raises(ValueError, match="eps=0"):
        craft_toward(lambda x, i: x[:, :2], torch.zeros(1, 3), torch.zeros(1, 2), torch.zeros(1, dtype=torch.long), eps=0)


def test_a_learned_adversary_trains_and_drives_the_victim(tmp_path, team):
    from torchrl_marl_attack.training.continuous_adversary import (load_continuous_adversary,
                                                                   train_continuous_adversary)

    path = tmp_path / "td3.safetensors"
    trained = train_continuous_adversary(team, total_steps=640, num_envs=16, warmup=160, output=str(path),
                                         progress=False, seed=3)
    loaded = load_continuous_adversary(path)
    x = torch.randn(5, trained.metadata["n_in"])
    assert torch.equal(loaded.net(x), trained.net(x))
    out = loaded.net(x)
    assert ((out >= team.low) & (out <= team.high)).all()
    direct = evaluate_continuous_attack(team, target="learned", crafter=None, direct=True, adversary=str(path),
                                        episodes=4, seed=0)
    assert direct["target_distance"] == 0 and direct["action_deviation"] > 0
    lured = evaluate_continuous_attack(team, target="learned", crafter="pgd", norm="l1", eps=4.0, adversary=loaded,
                                       episodes=4, seed=0, steps=12)
    assert lured["target_distance"] < lured["clean_target_distance"]
    with pytest.raises(ValueError, match="needs adversary="):
        evaluate_continuous_attack(team, target="learned", episodes=2)
    with pytest.raises(ValueError, match="trained for victim 0, not 1"):
        evaluate_continuous_attack(team, target="learned", adversary=loaded, victim=1, episodes=2)
    with pytest.raises(ValueError, match="continuous-action team"):
        train_continuous_adversary(object(), total_steps=10)


def test_the_train_adversary_recipe_trains_a_continuous_teams_adversary(tmp_path):
    import yaml

    from torchrl_marl_attack.experiments import compose_config
    from torchrl_marl_attack.recipes import config_dir
    from torchrl_marl_attack.training import train_adversary
    from torchrl_marl_attack.training.continuous_adversary import load_continuous_adversary

    (tmp_path / "team_factory.py").write_text(
        "import sys\nsys.path.insert(0, %r)\nfrom test_continuous import _actor\n\ndef make():\n    return _actor()\n"
        % str(__import__("pathlib").Path(__file__).parent))
    torch.save(_actor().state_dict(), tmp_path / "policy.pt")
    card = tmp_path / "team.yaml"
    card.write_text(yaml.safe_dump({"factory": "team_factory.py:make", "weights": "policy.pt", "task": TASK}))
    out = tmp_path / "adv"
    train_adversary(compose_config(config_dir(), "train_adversary", [f"team={card}", "total_steps=320",
                                                                      f"output_dir={out}"]))
    assert load_continuous_adversary(out / "final.safetensors").metadata["total_steps"] >= 320
    with pytest.raises(ValueError, match=r"\['lambda_'\] do not apply to a continuous-action team"):
        train_adversary(compose_config(config_dir(), "train_adversary", [f"team={card}", "lambda_=0.02",
                                                                          f"output_dir={tmp_path / 'no'}"]))
    assert not (tmp_path / "no").exists()
