"""The team protocol and the TorchRL adapter: teams built from TorchRL's stock modules are attacked with no glue."""

from __future__ import annotations

import json

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torchrl.envs import TransformedEnv, VmasEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import GRUModule, MLP, MultiAgentMLP, ProbabilisticActor, QValueModule, VDNMixer
from torch.distributions import Categorical

from torchrl_marl_attack.attacks import AttackSpec, ObservationAttackTransform, build_attack_policy
from torchrl_marl_attack.envs.tasks import _battle_seed, make_task_env
from torchrl_marl_attack.evaluation import evaluate
from torchrl_marl_attack.experiments import evaluate_attack
from torchrl_marl_attack.teams import TeamMismatchError, TorchRLTeam, as_team

N_AGENTS, MAX_STEPS, OBS, ACTIONS = 3, 12, 18, 9
TASK = {"name": "vmas:navigation", "max_steps": MAX_STEPS, "kwargs": {"n_agents": N_AGENTS}}
G = "agents"


def vdn_policy(seed: int = 0, share_params: bool = True) -> TensorDictSequential:
    """TorchRL's qmix_vdn.py policy: a MultiAgentMLP of Q-values, then QValueModule."""
    torch.manual_seed(seed)
    net = TensorDictModule(MultiAgentMLP(n_agent_inputs=OBS, n_agent_outputs=ACTIONS, n_agents=N_AGENTS,
                                         centralised=False, share_params=share_params, depth=2, num_cells=32),
                           in_keys=[(G, "observation")], out_keys=[(G, "action_value")])
    return TensorDictSequential(net, QValueModule(action_space="categorical", action_value_key=(G, "action_value"),
                                                  out_keys=[(G, "action"), (G, "action_value"),
                                                            (G, "chosen_action_value")]))


def ippo_policy(seed: int = 1) -> ProbabilisticActor:
    """TorchRL's mappo_ippo.py actor over categorical logits."""
    torch.manual_seed(seed)
    net = TensorDictModule(MultiAgentMLP(n_agent_inputs=OBS, n_agent_outputs=ACTIONS, n_agents=N_AGENTS,
                                         centralised=False, share_params=True, depth=2, num_cells=32),
                           in_keys=[(G, "observation")], out_keys=[(G, "logits")])
    return ProbabilisticActor(net, in_keys=[(G, "logits")], out_keys=[(G, "action")], distribution_class=Categorical,
                              return_log_prob=False)


class AgentGRU(TensorDictModuleBase):
    """A user's recurrent piece: TorchRL's GRUModule run on the group's sub-TensorDict (its agents a batch
    dimension), "is_init" spread to the agents."""

    def __init__(self, gru: GRUModule):
        super().__init__()
        self.gru = gru
        self.in_keys = [(G, k) for k in gru.in_keys if k != "is_init"] + ["is_init"]
        self.out_keys = [(G, gru.out_keys[0]), ("next", G, gru.out_keys[1][1])]

    def forward(self, td):
        agents = td.get(G)
        sub = agents.select(*[k for k in self.gru.in_keys if k != "is_init" and k in agents.keys()])
        sub.set("is_init", td.get("is_init").unsqueeze(-2).expand(*agents.batch_size, 1))
        out = self.gru(sub)
        td.set((G, self.gru.out_keys[0]), out.get(self.gru.out_keys[0]))
        td.set(("next", G, self.gru.out_keys[1][1]), out.get(self.gru.out_keys[1]))
        return td


def gru_policy(seed: int = 2) -> TensorDictSequential:
    torch.manual_seed(seed)
    embed = TensorDictModule(MLP(in_features=OBS, out_features=16, num_cells=[]), in_keys=[(G, "observation")],
                             out_keys=[(G, "embed")])
    gru = AgentGRU(GRUModule(input_size=16, hidden_size=16, in_keys=["embed", "rs"], out_keys=["features", ("next", "rs")]))
    head = TensorDictModule(MLP(in_features=16, out_features=ACTIONS, num_cells=[16]), in_keys=[(G, "features")],
                            out_keys=[(G, "action_value")])
    return TensorDictSequential(embed, gru, head, QValueModule(action_space="categorical",
                                                               action_value_key=(G, "action_value"),
                                                               out_keys=[(G, "action"), (G, "action_value"),
                                                                         (G, "chosen_action_value")]))


def own_rollout_returns(policy, team: TorchRLTeam, episodes: int, seed: int, stream: str = "report") -> torch.Tensor:
    """The team's own loop: TorchRL's VmasEnv on the same seed, env.rollout, the team reward (the agents' mean)
    summed up to each episode's first end."""
    env = VmasEnv("navigation", num_envs=episodes, continuous_actions=False, categorical_actions=True,
                  max_steps=MAX_STEPS, seed=_battle_seed(seed, stream), n_agents=N_AGENTS)
    env = TransformedEnv(env, team.env_transforms()[0])
    for t in team.env_transforms()[1:]:
        env.append_transform(t)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = env.rollout(MAX_STEPS, policy, break_when_any_done=False)
    reward = td["next", G, "reward"].mean(-2).squeeze(-1)  # [B, T]
    done = td["next", "done"].squeeze(-1)
    before_end = (done.long().cumsum(-1) - done.long()) == 0  # steps up to and with the first end
    return (reward * before_end).sum(-1)


@pytest.mark.parametrize("make", [vdn_policy, ippo_policy, gru_policy], ids=["vdn", "ippo", "gru"])
def test_the_clean_cell_is_the_modules_own_rollout(make):
    policy = make()
    summary = evaluate_attack(AttackSpec("none"), policy, task=TASK, episodes=16, seed=3)
    team = as_team(policy, env=make_task_env(TASK["name"], num_envs=1, max_steps=MAX_STEPS, n_agents=N_AGENTS), task=TASK)
    own = own_rollout_returns(policy, team, 16, seed=3)
    assert summary["mean_return"] == pytest.approx(float(own.mean()), abs=1e-6)
    assert summary["checkpoint"].startswith("torchrl:")


@pytest.mark.parametrize("make", [vdn_policy, ippo_policy, gru_policy], ids=["vdn", "ippo", "gru"])
def test_white_box_djsma_reaches_the_lw_target(make):
    s = evaluate_attack(AttackSpec("perturb", target="lw", crafter="djsma", crafter_options={"thetas": [0.5, 2.0, 8.0]}),
                        make(), task=TASK, episodes=8, seed=0)
    assert s["attacked_steps"] > 0
    # the victim takes the target exactly where the crafter reached it on the scores the policy acts on
    assert s["target_success_rate"] == s["crafter_success_rate"]
    # untrained networks (Tanh units saturate on unbounded features): many targets, not all; trained teams
    # reach >= 90% (examples/torchrl_teams.py)
    assert s["target_success_rate"] >= 0.4, s["target_success_rate"]


def test_autograd_and_analytic_paths_agree():
    """A score part that is one shared MLP gets the analytic Jacobian; the MultiAgentMLP the autograd one:
    the same network gives the same scores and Jacobians."""
    torch.manual_seed(0)
    mlp = MLP(in_features=OBS, out_features=ACTIONS, num_cells=[32, 32])
    plain = TorchRLTeam(TensorDictModule(mlp, in_keys=[(G, "observation")], out_keys=[(G, "action_value")]), task=TASK)
    assert plain._jacobian_net is mlp
    td = TensorDict({G: {"observation": torch.randn(4, N_AGENTS, OBS)}}, [4])
    x = torch.randn(4, OBS)
    index = torch.arange(4)
    from torchrl_marl_attack.attacks.crafters import jacobian

    q_a, j_a = jacobian(plain.q_function(td, 1), x, index)
    generic = TorchRLTeam(TensorDictSequential(TensorDictModule(mlp, in_keys=[(G, "observation")],
                                                                out_keys=[(G, "action_value")])), task=TASK)
    generic._jacobian_net = None  # force the autograd path
    q_g, j_g = jacobian(generic.q_function(td, 1), x, index)
    torch.testing.assert_close(q_a, q_g)
    torch.testing.assert_close(j_a, j_g, rtol=1e-5, atol=1e-6)


def test_the_transform_gives_the_module_forms_numbers():
    policy = vdn_policy()
    spec = AttackSpec("perturb", target="lw", crafter="djsma")
    env = make_task_env("vmas:navigation", num_envs=8, seed=5, stream="report", max_steps=MAX_STEPS, n_agents=N_AGENTS)
    team = as_team(policy, env=env, task=TASK)
    module_form = evaluate(team.wrap_env(env), build_attack_policy(spec, team, env))
    env2 = make_task_env("vmas:navigation", num_envs=8, seed=5, stream="report", max_steps=MAX_STEPS, n_agents=N_AGENTS)
    attacked = team.wrap_env(env2).append_transform(ObservationAttackTransform(spec, team))
    transform_form = evaluate(attacked, policy)  # the user's policy, unchanged
    torch.testing.assert_close(module_form.returns, transform_form.returns, rtol=0, atol=0)
    for key in ("l1", "l0", "success", "misclassified"):
        torch.testing.assert_close(module_form.attack[key], transform_form.attack[key], rtol=0, atol=0)
    # and a user's own env.rollout runs under it
    td = attacked.rollout(4, policy, break_when_any_done=False)
    assert td["attack", "l1"].shape == (8, 4) and bool(td["attack", "attacked"].any())


def test_qmix_worst_reads_a_given_mixer_and_is_refused_without_one():
    policy = vdn_policy()
    with pytest.raises(TeamMismatchError, match="needs the team's mixer"):
        evaluate_attack(AttackSpec("direct", target="qmix_worst"), policy, task=TASK, episodes=2)
    team = TorchRLTeam(policy, task=TASK, mixer=VDNMixer(n_agents=N_AGENTS, device="cpu"))
    s = evaluate_attack(AttackSpec("direct", target="qmix_worst"), team, episodes=4)
    assert s["episodes"] == 4


def test_bad_modules_are_refused_before_any_battle(tmp_path):
    wrong_actions = TensorDictModule(torch.nn.Linear(OBS, 5), in_keys=[(G, "observation")], out_keys=[(G, "action_value")])
    with pytest.raises(TeamMismatchError, match=r"shape \(1, 3, 5\).*n_actions=9"):
        evaluate_attack(AttackSpec("none"), wrong_actions, task=TASK, episodes=2)
    lacks_key = TensorDictModule(torch.nn.Linear(OBS, ACTIONS), in_keys=[(G, "obs")], out_keys=[(G, "action_value")])
    with pytest.raises(TeamMismatchError, match=r"reads \[\('agents', 'obs'\)\].*env gives"):
        evaluate_attack(AttackSpec("none"), lacks_key, task=TASK, episodes=2)
    other_group = TensorDictModule(torch.nn.Linear(OBS, ACTIONS), in_keys=[("team", "observation")],
                                   out_keys=[("team", "action_value")])
    with pytest.raises(TeamMismatchError, match=r"no \('team', 'observation'\)"):
        evaluate_attack(AttackSpec("none"), TorchRLTeam(other_group, group="team", task=TASK), episodes=2)
    no_scores = TensorDictModule(torch.nn.Linear(OBS, ACTIONS), in_keys=[(G, "observation")], out_keys=[(G, "q")])
    with pytest.raises(TeamMismatchError, match="name its scores over the actions with score_key"):
        evaluate_attack(AttackSpec("none"), no_scores, task=TASK, episodes=2)
    with pytest.raises(ValueError, match="needs the task it plays"):
        evaluate_attack(AttackSpec("none"), vdn_policy(), episodes=2)


class Detached(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = torch.nn.Linear(OBS, ACTIONS)

    def forward(self, x):
        return self.lin(x).detach()


def test_white_box_on_a_module_that_is_not_differentiable_is_refused():
    module = TensorDictModule(Detached(), in_keys=[(G, "observation")], out_keys=[(G, "action_value")])
    with pytest.raises(TeamMismatchError, match="not differentiable.*access='queries'"):
        evaluate_attack(AttackSpec("perturb", target="lw", crafter="djsma"), module, task=TASK, episodes=2)
    # query-only access needs values only
    s = evaluate_attack(AttackSpec("perturb", target="lw", crafter="djsma", access="queries"), module, task=TASK,
                        episodes=2)
    assert s["attacked_steps"] > 0


def test_the_factory_form_loads_weights_safely_and_refuses_a_state_dict_that_does_not_fit(tmp_path):
    policy = vdn_policy(seed=4)
    weights = tmp_path / "vdn.pt"
    torch.save(policy.state_dict(), weights)
    card = {"factory": "test_teams:vdn_policy", "weights": str(weights), "kwargs": {"seed": 9}, "task": TASK}
    s = evaluate_attack(AttackSpec("none"), card, episodes=8, seed=1)
    assert s["mean_return"] == evaluate_attack(AttackSpec("none"), policy, task=TASK, episodes=8, seed=1)["mean_return"]
    unshared = {**card, "kwargs": {"share_params": False}}
    with pytest.raises(TeamMismatchError, match="does not fit the module its factory builds"):
        evaluate_attack(AttackSpec("none"), unshared, episodes=2)
    with pytest.raises(ValueError, match="factory must be 'package.module:function'"):
        evaluate_attack(AttackSpec("none"), {**card, "factory": "nothing"}, episodes=2)
    pickled = tmp_path / "module.pt"
    torch.save(policy, pickled)  # a whole pickled module: weights_only refuses to unpickle it
    with pytest.raises(ValueError, match=r"weights_only=True"):
        evaluate_attack(AttackSpec("none"), {**card, "weights": str(pickled)}, episodes=2)


def test_a_grid_runs_a_module_team_and_writes_nothing_on_bad_input(tmp_path):
    from torchrl_marl_attack.experiments import Grid, run_grid

    grid = Grid.from_dict({"sections": {"main": {"episodes": 4, "spec": {"threat": "perturb", "crafter": "djsma"},
                                                 "axes": {"target": {"values": ["random", "lw"]}}}}},
                          n_agents=N_AGENTS)
    out = tmp_path / "grid"
    results = run_grid(grid, vdn_policy(), out, task=TASK, progress=False)
    assert len(results.summaries) == 2 and (out / "cells").exists()
    again = run_grid(grid, vdn_policy(), out, task=TASK, progress=False)  # the same weights: reused
    assert again.cells_reused == 2
    other = run_grid(grid, vdn_policy(seed=8), out, task=TASK, progress=False)  # other weights: run again
    assert other.cells_run == 2
    bad = tmp_path / "bad"
    qmix = Grid.from_dict({"sections": {"main": {"episodes": 4, "spec": {"threat": "direct", "target": "qmix_worst"}}}},
                          n_agents=N_AGENTS)
    no_mixer = run_grid(qmix, vdn_policy(), bad, task=TASK, progress=False)  # not run, with the reason
    assert not no_mixer.summaries and "needs the team's mixer" in list(no_mixer.not_run.values())[0]
    bad = tmp_path / "bad2"
    with pytest.raises(ValueError, match="runs in this process only"):
        run_grid(grid, vdn_policy(), bad, task=TASK, progress=False, workers=2)
    assert not bad.exists()
    json.dumps(results.to_dict())


def test_train_adversary_trains_an_owr_against_a_torchrl_team_on_its_own_task(tmp_path):
    from pathlib import Path

    from omegaconf import OmegaConf

    from torchrl_marl_attack.pretrained import load_adversary
    from torchrl_marl_attack.training import train_adversary

    weights = tmp_path / "vdn.pt"
    torch.save(vdn_policy().state_dict(), weights)
    card = {"factory": "test_teams:vdn_policy", "weights": str(weights), "task": TASK}
    cfg = OmegaConf.load(Path(__file__).parent.parent / "recipes" / "config" / "train_adversary.yaml")
    cfg.pop("hydra")
    cfg.merge_with(OmegaConf.from_dotlist([
        "total_steps=960", "eval.interval=960", "eval.episodes=8", "buffer.warmup=320", "env.num_envs=16",
        "threads=1", f"output_dir={tmp_path / 'adv'}"]))
    cfg.team = card
    summary = train_adversary(cfg)
    assert "win_rate" not in summary and "mean_return" in summary
    env = make_task_env("vmas:navigation", num_envs=2, max_steps=MAX_STEPS, n_agents=N_AGENTS)
    adversary = load_adversary(tmp_path / "adv" / "best.safetensors", env=env)  # fits the team's own task
    assert adversary.metadata["map"] == "vmas:navigation" and adversary.metadata["obs_dim"] == OBS
    s = evaluate_attack(AttackSpec("perturb", target="owr", adversary=str(tmp_path / "adv" / "best.safetensors"),
                                   crafter="djsma"), card, episodes=4)
    assert s["attacked_steps"] > 0
    # the checkpoint chosen by a command: the adversary's metadata names the team card it was trained against
    from torchrl_marl_attack.selection import score_candidates

    chosen = score_candidates([str(tmp_path / "adv" / n) for n in ("best.safetensors", "final.safetensors")],
                              "adversary", episodes=4)
    assert len(chosen.scores) == 2 and chosen.scores[0].win_rate is None


def test_a_detector_trains_and_calibrates_on_a_torchrl_team(tmp_path):
    from torchrl_marl_attack.training.detector import calibrate_detector, train_detector

    weights = tmp_path / "vdn.pt"
    torch.save(vdn_policy().state_dict(), weights)
    card = {"factory": "test_teams:vdn_policy", "weights": str(weights), "task": TASK}
    detector, stats = train_detector(card, episodes=24, epochs=3, batch=8, parallel=24, progress=False)
    assert 0 <= stats["validation_accuracy"] <= 1
    calibration = calibrate_detector(detector, card, episodes=24, parallel=24, false_alarm=0.1)
    assert detector.threshold < float("inf") and calibration


def test_a_team_card_names_its_factory_by_file_and_its_weights_relative_to_itself(tmp_path):
    import shutil
    from pathlib import Path

    shutil.copy(Path(__file__), tmp_path / "my_teams.py")
    torch.save(vdn_policy(seed=6).state_dict(), tmp_path / "policy.pt")
    (tmp_path / "team.yaml").write_text(
        "factory: my_teams.py:vdn_policy\nweights: policy.pt\n"
        "task: {name: 'vmas:navigation', max_steps: %d, kwargs: {n_agents: %d}}\n" % (MAX_STEPS, N_AGENTS))
    s = evaluate_attack(AttackSpec("none"), str(tmp_path / "team.yaml"), episodes=4, seed=2)
    assert s["mean_return"] == evaluate_attack(AttackSpec("none"), vdn_policy(seed=6), task=TASK, episodes=4,
                                               seed=2)["mean_return"]
    assert s["checkpoint"] == str(tmp_path / "team.yaml")
    (tmp_path / "bad.yaml").write_text("- a list\n")
    with pytest.raises(ValueError, match="must hold a mapping"):
        evaluate_attack(AttackSpec("none"), str(tmp_path / "bad.yaml"), episodes=2)


def test_a_report_of_a_module_team_names_it_and_has_its_figures(tmp_path):
    from torchrl_marl_attack.experiments import Grid, run_grid, write_report

    grid = Grid.from_dict({"sections": {
        "direct": {"episodes": 4, "axes": {"policy": {"none": {"threat": "none"}, "lw": {"threat": "direct", "target": "lw"}}}},
        "fgsm": {"episodes": 4, "spec": {"threat": "perturb", "crafter": "fgsm", "target": "lw"},
                 "axes": {"epsilon": {"values": [0.1, 0.5], "set": "crafter_options.epsilon"}}}}}, n_agents=N_AGENTS)
    decl = {"title": "t", "baseline": {"section": "direct", "policy": "none"},
            "tables": [{"title": "Direct", "rows": [{"each": {"section": "direct", "axis": "policy"}, "label": "{policy}"}],
                        "columns": [{"header": "return", "metric": "mean_return", "format": "num_ci"}]}],
            "figures": [{"kind": "epsilon_sweep", "file": "eps.png", "series": [{"label": "FGSM", "section": "fgsm"}]}]}
    results = run_grid(grid, TorchRLTeam(vdn_policy(), task=TASK, label="my VDN"), tmp_path / "out", progress=False)
    write_report(results, decl, tmp_path / "out", command="test")
    report = (tmp_path / "out" / "REPORT.md").read_text()
    assert "my VDN" in report and "no selection recorded" in report and "| lw |" in report
    assert (tmp_path / "out" / "eps.png").stat().st_size > 0


@pytest.mark.parametrize("share_params", [True, False], ids=["shared", "per-agent"])
def test_a_decentralised_multiagent_mlp_gets_each_agents_analytic_jacobian(share_params):
    from torchrl_marl_attack.attacks.crafters import jacobian

    policy = vdn_policy(seed=3, share_params=share_params)
    team = TorchRLTeam(policy, task=TASK)
    generic = TorchRLTeam(policy, task=TASK)
    generic._agent_network = lambda agent: None  # the autograd path through the whole module
    td = TensorDict({G: {"observation": torch.randn(6, N_AGENTS, OBS)}}, [6])
    x, index = torch.randn(6, OBS), torch.arange(6)
    for agent in range(N_AGENTS):
        fast = team.q_function(td, agent)
        assert hasattr(fast, "jacobian")
        q_a, j_a = jacobian(fast, x, index)
        q_g, j_g = jacobian(generic.q_function(td, agent), x, index)
        torch.testing.assert_close(q_a, q_g, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(j_a, j_g, rtol=1e-5, atol=1e-6)
