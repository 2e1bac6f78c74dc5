"""pymarl / EPyMARL teams: files written the way pymarl writes them, by an independent implementation of its
``RNNAgent`` and ``QMixer`` (below, from pymarl's description: nothing of this project's networks), play the
battle through :func:`torchrl_marl_attack.teams.load_pymarl_team` with the same Q-values and actions."""

import json
import os

import pytest
import torch
import torch.nn.functional as F
from torch import nn
from torchrl.envs.utils import step_mdp

from torchrl_marl_attack.envs.tasks import make_task_env
from torchrl_marl_attack.teams import TeamMismatchError, convert_pymarl_team, load_pymarl_team

BASE, N_ACT, N_AG, STATE = 80, 11, 5, 120  # 2s3z in SMAC's layout


class RNNAgent(nn.Module):
    """pymarl's ``RNNAgent`` (``src/modules/agents/rnn_agent.py``); ``use_rnn=False``: EPyMARL's MLP form."""

    def __init__(self, input_shape, hidden=64, n_actions=N_ACT, use_rnn=True):
        super().__init__()
        self.use_rnn, self.hidden = use_rnn, hidden
        self.fc1 = nn.Linear(input_shape, hidden)
        self.rnn = nn.GRUCell(hidden, hidden) if use_rnn else nn.Linear(hidden, hidden)
        self.fc2 = nn.Linear(hidden, n_actions)

    def forward(self, inputs, hidden_state):
        x = F.relu(self.fc1(inputs))
        h = self.rnn(x, hidden_state) if self.use_rnn else F.relu(self.rnn(x))
        return self.fc2(h), h


class QMixer(nn.Module):
    """pymarl's ``QMixer`` (``src/modules/mixers/qmix.py``), one- or two-layer hypernetworks."""

    def __init__(self, n_agents=N_AG, state_dim=STATE, embed_dim=32, hypernet_layers=1, hypernet_embed=64):
        super().__init__()
        self.n_agents, self.state_dim, self.embed_dim = n_agents, state_dim, embed_dim
        if hypernet_layers == 1:
            self.hyper_w_1 = nn.Linear(state_dim, embed_dim * n_agents)
            self.hyper_w_final = nn.Linear(state_dim, embed_dim)
        else:
            self.hyper_w_1 = nn.Sequential(nn.Linear(state_dim, hypernet_embed), nn.ReLU(),
                                           nn.Linear(hypernet_embed, embed_dim * n_agents))
            self.hyper_w_final = nn.Sequential(nn.Linear(state_dim, hypernet_embed), nn.ReLU(),
                                               nn.Linear(hypernet_embed, embed_dim))
        self.hyper_b_1 = nn.Linear(state_dim, embed_dim)
        self.V = nn.Sequential(nn.Linear(state_dim, embed_dim), nn.ReLU(), nn.Linear(embed_dim, 1))

    def forward(self, agent_qs, states):
        bs = agent_qs.size(0)
        states = states.reshape(-1, self.state_dim)
        agent_qs = agent_qs.view(-1, 1, self.n_agents)
        w1 = torch.abs(self.hyper_w_1(states)).view(-1, self.n_agents, self.embed_dim)
        b1 = self.hyper_b_1(states).view(-1, 1, self.embed_dim)
        hidden = F.elu(torch.bmm(agent_qs, w1) + b1)
        w_final = torch.abs(self.hyper_w_final(states)).view(-1, self.embed_dim, 1)
        v = self.V(states).view(-1, 1, 1)
        return (torch.bmm(hidden, w_final) + v).view(bs, -1, 1)


def _inputs(obs, last_onehot, last_action, agent_id):
    """pymarl's ``BasicMAC._build_inputs`` on the battle: SMAC's observation (its first 80 features), the last
    action taken (zeros at the first step), the agent id."""
    parts = [obs[..., :BASE]]
    if last_action:
        parts.append(last_onehot)
    if agent_id:
        parts.append(torch.eye(N_AG).expand(obs.shape[0], N_AG, N_AG))
    return torch.cat(parts, dim=-1)


def _write(tmp_path, agent, mixer=None, config=None):
    torch.save(agent.state_dict(), tmp_path / "agent.th")
    if mixer is not None:
        torch.save(mixer.state_dict(), tmp_path / "mixer.th")
    if config is not None:
        (tmp_path / "config.json").write_text(json.dumps(config))
    return tmp_path / "agent.th", (tmp_path / "mixer.th" if mixer is not None else None)


def _play_and_compare(team, agent, mixer, last_action, agent_id, battles=6, steps=40, seed=3):
    """Plays ``team`` on the battle; at every step of every battle not yet over, the independent agent's
    Q-values (from its own hidden state and pymarl's inputs) and mixer against the team's. Returns the max
    abs differences (Q, Q_tot) and how many actions differed, of how many (agent steps compared)."""
    env = team.wrap_env(make_task_env("2s3z", num_envs=battles, seed=seed))
    policy = team.policy()
    td = env.reset()
    h = torch.zeros(battles * N_AG, agent.hidden)
    last = torch.zeros(battles, N_AG, N_ACT)
    active = torch.ones(battles, dtype=torch.bool)
    q_diff = qtot_diff = 0.0
    wrong = compared = 0
    with torch.no_grad():
        for _ in range(steps):
            td = policy(td)
            q, h = agent(_inputs(td["agents", "observation"], last, last_action, agent_id).reshape(battles * N_AG, -1), h)
            q = q.reshape(battles, N_AG, N_ACT)
            # the agents alive (more than the no-op legal): a dead agent's last action differs (module docstring)
            alive = (td["agents", "action_mask"].sum(-1) > 1) & active[:, None]
            mask = td["agents", "action_mask"] & alive[..., None]
            ours = td["agents", "action_value"]
            if mask.any():
                q_diff = max(q_diff, (ours - q).abs()[mask].max().item())
            ref_action = q.masked_fill(~td["agents", "action_mask"], -float("inf")).argmax(-1)
            wrong += int((ref_action != td["agents", "action"])[alive].sum())
            compared += int(alive.sum())
            if mixer is not None:  # pymarl's mixer on the team's own chosen values
                ref_tot = mixer(td["agents", "chosen_action_value"].squeeze(-1), td["state"]).reshape(battles, 1)
                tot = team.mixer(td.clone())["chosen_action_value"]
                qtot_diff = max(qtot_diff, (tot - ref_tot).abs()[active].max().item())
            last = F.one_hot(td["agents", "action"], N_ACT).float()
            td = env.step(td)
            active &= ~td["next", "done"].reshape(-1)
            if not active.any():
                break
            td = step_mdp(td)
    assert compared > 50
    return q_diff, qtot_diff, wrong


def _shipped_as_pymarl(shipped_team):
    """The shipped team's weights in pymarl's modules (GRU -> GRUCell: the same gates in the same order)."""
    qnet = shipped_team.qnet
    agent = RNNAgent(96)
    agent.fc1.load_state_dict(qnet.fc1.state_dict())
    agent.fc2.load_state_dict(qnet.fc2.state_dict())
    agent.rnn.load_state_dict({k[:-3]: v for k, v in qnet.rnn.state_dict().items()})
    mixer = QMixer()
    mixer.load_state_dict(shipped_team.mixer.module.state_dict())
    return agent, mixer


def test_a_pymarl_checkpoint_of_the_shipped_weights_plays_with_pymarls_q_values(tmp_path, shipped_team):
    agent, mixer = _shipped_as_pymarl(shipped_team)
    config = {"obs_last_action": True, "obs_agent_id": True, "mixer": "qmix", "mixing_embed_dim": 32,
              "hypernet_layers": 1, "rnn_hidden_dim": 64, "agent": "rnn", "env": "sc2",
              "env_args": {"map_name": "2s3z"}}
    agent_file, mixer_file = _write(tmp_path, agent, mixer, config)
    team = load_pymarl_team(agent_file, mixer_file, config=tmp_path / "config.json")
    q_diff, qtot_diff, wrong = _play_and_compare(team, agent, mixer, True, True)
    print(f"pymarl RNNAgent vs adapter: max |dQ| = {q_diff:.2e}, max |dQ_tot| = {qtot_diff:.2e}, "
          f"{wrong} actions differ")
    assert q_diff < 1e-4 and qtot_diff < 1e-4 and wrong == 0


@pytest.mark.parametrize("last_action,agent_id,use_rnn,layers", [
    (False, True, True, 2), (True, False, True, 1), (False, False, False, 2), (True, True, False, 1)])
def test_every_input_flag_and_agent_form_gives_pymarls_q_values(tmp_path, last_action, agent_id, use_rnn, layers):
    torch.manual_seed(0)
    n_in = BASE + N_ACT * last_action + N_AG * agent_id
    agent, mixer = RNNAgent(n_in, use_rnn=use_rnn), QMixer(hypernet_layers=layers)
    agent_file, mixer_file = _write(tmp_path, agent, mixer)
    team = load_pymarl_team(agent_file, mixer_file, map_name="2s3z", obs_last_action=last_action,
                            obs_agent_id=agent_id)
    assert team.metadata["source"]["hypernet_layers"] == layers
    q_diff, qtot_diff, wrong = _play_and_compare(team, agent, mixer, last_action, agent_id, battles=4, steps=25)
    print(f"flags ({last_action}, {agent_id}), rnn={use_rnn}, hypernet_layers={layers}: max |dQ| = {q_diff:.2e}, "
          f"max |dQ_tot| = {qtot_diff:.2e}")
    assert q_diff < 1e-4 and qtot_diff < 1e-4 and wrong == 0


def test_the_first_steps_last_action_is_read_as_zeros(tmp_path):
    """pymarl feeds no last action at a battle's first step; the battle's observation holds the no-op there.
    With the no-op column of fc1 made large, the first step's Q-values show which one the team reads."""
    torch.manual_seed(1)
    agent = RNNAgent(96)
    with torch.no_grad():
        agent.fc1.weight[:, BASE] = 50.0  # last_action/0, the no-op
    agent_file, _ = _write(tmp_path, agent)
    team = load_pymarl_team(agent_file, map_name="2s3z", mixer_kind="vdn")
    env = team.wrap_env(make_task_env("2s3z", num_envs=2, seed=0))
    td = team.policy()(env.reset())
    assert td["agents", "observation"][..., BASE].eq(1).all()  # the battle's own layout: no-op one-hot
    inputs = _inputs(td["agents", "observation"], torch.zeros(2, N_AG, N_ACT), True, True)
    q, _ = agent(inputs.reshape(10, -1), torch.zeros(10, 64))
    mask = td["agents", "action_mask"]
    assert torch.allclose(td["agents", "action_value"][mask], q.reshape(2, N_AG, N_ACT)[mask], atol=1e-5)
    # and the crafters' view of the first step reads it the same way
    q_fn = team.q_function(td, 0)
    x = td["agents", "observation"][:, 0]
    assert torch.allclose(q_fn(x, torch.arange(2)), q.reshape(2, N_AG, N_ACT)[:, 0], atol=1e-5)
    values, jac = q_fn.jacobian(x, torch.arange(2))
    assert torch.allclose(values, q.reshape(2, N_AG, N_ACT)[:, 0], atol=1e-5)
    assert jac[..., BASE:BASE + N_ACT].abs().max() == 0


def test_the_converted_checkpoint_plays_the_same_and_the_grid_runs_on_it(tmp_path, shipped_team):
    from torchrl_marl_attack.attacks import AttackSpec
    from torchrl_marl_attack.experiments import evaluate_attack

    agent, mixer = _shipped_as_pymarl(shipped_team)
    agent_file, mixer_file = _write(tmp_path, agent, mixer)
    out = tmp_path / "team.safetensors"
    convert_pymarl_team(agent_file, mixer_file, map_name="2s3z", output=out)
    direct = load_pymarl_team(agent_file, mixer_file, map_name="2s3z")
    assert direct.fingerprint() == load_pymarl_team(agent_file, mixer_file, map_name="2s3z").fingerprint()
    spec = AttackSpec("perturb", target="lw", crafter="djsma")
    a = evaluate_attack(spec, str(out), episodes=8, seed=0, stream="report")
    b = evaluate_attack(spec, direct, episodes=8, seed=0, stream="report")
    assert a["mean_return"] == b["mean_return"] and a["win_rate"] == b["win_rate"]
    clean = evaluate_attack(AttackSpec("none"), str(out), episodes=16, seed=0, stream="report")
    assert clean["win_rate"] > 0.5  # the shipped weights, read as pymarl reads them, still win
    assert a["win_rate"] < clean["win_rate"]


def test_bad_pymarl_files_are_refused_by_name_before_any_battle(tmp_path):
    torch.manual_seed(0)
    odd = RNNAgent(90)  # fits no flag combination of 2s3z (80, 85, 91, 96)
    agent_file, _ = _write(tmp_path, odd)
    with pytest.raises(TeamMismatchError, match=r"fc1 reads 90 inputs.*obs_last_action=True, obs_agent_id=True: 96"):
        load_pymarl_team(agent_file, map_name="2s3z", mixer_kind="vdn")
    fits_without_id = RNNAgent(91)
    agent_file, _ = _write(tmp_path, fits_without_id)
    with pytest.raises(TeamMismatchError, match=r"fc1 reads 91 inputs.*with \{'obs_agent_id': True\}"):
        load_pymarl_team(agent_file, map_name="2s3z", mixer_kind="vdn", obs_agent_id=True)
    assert load_pymarl_team(agent_file, map_name="2s3z", mixer_kind="vdn").metadata["source"]["obs_agent_id"] is False
    with pytest.raises(TeamMismatchError, match="scores 11 actions, map '3m' has 9"):
        load_pymarl_team(agent_file, map_name="3m", mixer_kind="vdn")
    torch.save({"fc1.weight": torch.zeros(2, 2)}, tmp_path / "other.th")
    with pytest.raises(TeamMismatchError, match="not a pymarl / EPyMARL RNNAgent state dict"):
        load_pymarl_team(tmp_path / "other.th", map_name="2s3z", mixer_kind="vdn")
    torch.save({"agents.0.fc1.weight": torch.zeros(2, 2)}, tmp_path / "ns.th")
    with pytest.raises(TeamMismatchError, match="non-shared agents"):
        load_pymarl_team(tmp_path / "ns.th", map_name="2s3z", mixer_kind="vdn")
    torch.save(QMixer(state_dim=48).state_dict(), tmp_path / "mixer.th")
    with pytest.raises(TeamMismatchError, match="state of 48, map '2s3z' has 120"):
        load_pymarl_team(agent_file, tmp_path / "mixer.th", map_name="2s3z")
    with pytest.raises(ValueError, match="env='gymma'"):
        load_pymarl_team(agent_file, config={"env": "gymma", "env_args": {"map_name": "2s3z"}})
    with pytest.raises(ValueError, match="which SMAC map"):
        load_pymarl_team(agent_file, mixer_kind="vdn")
    with pytest.raises(ValueError, match=r"obs_agent_id=True given, the pymarl config says False"):
        load_pymarl_team(agent_file, config={"obs_agent_id": False, "map_name": "2s3z"}, obs_agent_id=True,
                         mixer_kind="vdn")
    out = tmp_path / "never.safetensors"
    with pytest.raises(TeamMismatchError):
        convert_pymarl_team(tmp_path / "other.th", map_name="2s3z", mixer_kind="vdn", output=out)
    assert not os.path.exists(out)


def test_a_pymarl_team_card_and_the_import_command(tmp_path, capsys):
    from torchrl_marl_attack.attacks import AttackSpec
    from torchrl_marl_attack.cli import main as tma
    from torchrl_marl_attack.experiments import evaluate_attack
    from torchrl_marl_attack.pretrained import read_metadata
    from torchrl_marl_attack.teams import team_source

    torch.manual_seed(2)
    run = tmp_path / "results"
    run.mkdir()
    _write(run, RNNAgent(85), QMixer(hypernet_layers=2),
           {"obs_last_action": False, "obs_agent_id": True, "mixer": "qmix", "env_args": {"map_name": "2s3z"}})
    card = tmp_path / "team.yaml"
    card.write_text("format: pymarl\nagent: results/agent.th\nmixer: results/mixer.th\nconfig: results/config.json\n")
    source = team_source(str(card))
    assert source.form == "pymarl" and source.metadata == {"map": "2s3z"}
    spec = AttackSpec("perturb", target="lw", crafter="fgsm")
    by_card = evaluate_attack(spec, str(card), episodes=4, seed=0, stream="report")
    out = tmp_path / "team.safetensors"
    assert tma(["import-pymarl", "--agent", str(run / "agent.th"), "--mixer", str(run / "mixer.th"),
                "--config", str(run / "config.json"), "--out", str(out)]) == 0
    assert "obs_last_action=False" in capsys.readouterr().out
    assert read_metadata(out)["mixer"]["hypernet_layers"] == 2
    by_file = evaluate_attack(spec, str(out), episodes=4, seed=0, stream="report")
    assert by_card["mean_return"] == by_file["mean_return"]
    with pytest.raises(ValueError, match=r"unknown field\(s\) \['weights'\]"):
        team_source({"format": "pymarl", "agent": str(run / "agent.th"), "weights": "x"})
    with pytest.raises(ValueError, match="team format 'epymarl2' is unknown"):
        team_source({"format": "epymarl2", "agent": str(run / "agent.th")})
    with pytest.raises(FileNotFoundError, match="pymarl team mixer"):
        team_source({"format": "pymarl", "agent": str(run / "agent.th"), "mixer": "nowhere.th", "map_name": "2s3z"})


def test_export_writes_pymarls_files_of_the_shipped_team(tmp_path, shipped_team):
    from torchrl_marl_attack.teams import export_pymarl_team

    paths = export_pymarl_team("pretrained:qmix_2s3z", tmp_path / "run")
    agent, mixer = _shipped_as_pymarl(shipped_team)
    stored = torch.load(paths["agent"], weights_only=True)
    assert stored.keys() == agent.state_dict().keys()
    assert all(torch.equal(stored[k], v) for k, v in agent.state_dict().items())
    stored_mixer = torch.load(paths["mixer"], weights_only=True)
    assert all(torch.equal(stored_mixer[k], v) for k, v in mixer.state_dict().items())
    config = json.loads(open(paths["config"]).read())
    assert (config["obs_last_action"], config["obs_agent_id"], config["env_args"]["map_name"]) == (True, True, "2s3z")
    back = load_pymarl_team(paths["agent"], paths["mixer"], config=paths["config"])
    with pytest.raises(ValueError, match="read from pymarl's files"):
        export_pymarl_team(back, tmp_path / "again")
