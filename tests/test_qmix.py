"""The victim team: Q-network, masked action selection, QMIX loss, checkpoints, training."""

import copy
import json
import warnings
from pathlib import Path

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrl_marl_attack.experiments import compose_config
from safetensors import SafetensorError
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.envs.utils import ExplorationType, check_env_specs, set_exploration_type
from torchrl.objectives import ValueEstimators

import torchrl_marl_attack as tma
from torchrl_marl_attack.modules import AgentQNetwork, AnnealedEGreedy, make_exploration, make_mixer, make_team_policy, team_env
from torchrl_marl_attack.objectives import RecurrentQMixerLoss
from torchrl_marl_attack.pretrained import CheckpointMismatchError, load_team, save_team

ROOT = Path(__file__).resolve().parents[1]


def _episode_batch(B=3, T=5, A=2, D=8, n=4, S=6, lengths=(5, 3, 1), seed=0):
    g = torch.Generator().manual_seed(seed)
    valid = torch.arange(T)[None] < torch.tensor(lengths)[:, None]
    mask = torch.rand(B, T, A, n, generator=g) > 0.3
    mask[..., 1] = True  # at least one legal action
    next_mask = torch.rand(B, T, A, n, generator=g) > 0.3
    next_mask[..., 2] = True
    terminated = torch.zeros(B, T, 1, dtype=torch.bool)
    terminated[0, 4] = True
    terminated[1, 2] = True
    batch = TensorDict({
        "agents": {"observation": torch.randn(B, T, A, D, generator=g), "action_mask": mask,
                   "action": torch.randint(n, (B, T, A), generator=g)},
        "state": torch.randn(B, T, S, generator=g),
        ("collector", "mask"): valid,
        "next": {"agents": {"observation": torch.randn(B, T, A, D, generator=g), "action_mask": next_mask},
                 "state": torch.randn(B, T, S, generator=g), "reward": torch.rand(B, T, 1, generator=g),
                 "terminated": terminated},
    }, [B, T])
    return batch


def _module_with(params, module):
    clone = copy.deepcopy(module)
    params.to_module(clone)
    return clone


@pytest.mark.parametrize("recurrent", [True, False])
@pytest.mark.parametrize("double_q", [True, False])
@pytest.mark.parametrize("mixer_kind", ["qmix", "vdn"])
def test_loss_equals_a_hand_computed_target(recurrent, double_q, mixer_kind):
    torch.manual_seed(0)
    net = AgentQNetwork(obs_dim=8, n_actions=4, n_agents=2, hidden_size=16, recurrent=recurrent)
    mixer = make_mixer(mixer_kind, n_agents=2, state_dim=6, embed_dim=8)
    loss = RecurrentQMixerLoss(net, mixer, double_q=double_q)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    with torch.no_grad():  # make the target networks differ from the online ones
        loss.target_local_value_network_params.apply(lambda p: p.add_(0.3 * torch.randn_like(p)))
        loss.target_mixer_network_params.apply(lambda p: p.add_(0.3 * torch.randn_like(p)))
    batch = _episode_batch()
    got = loss(batch)["loss"]

    # By hand: step each network through each episode, carrying its own GRU state.
    online = _module_with(loss.local_value_network_params, net)
    target = _module_with(loss.target_local_value_network_params, net)
    mix_on = _module_with(loss.mixer_network_params, mixer).module
    mix_tg = _module_with(loss.target_mixer_network_params, mixer).module
    mixes = (lambda m, q, s: m(q, s)) if mixer_kind == "qmix" else (lambda m, q, s: m(q))
    B, T = batch.batch_size
    errors = []
    with torch.no_grad():
        for b in range(B):
            h_on = torch.zeros(2, 16)
            h_tg = torch.zeros(2, 16)
            seq = [batch["agents", "observation"][b, 0]] + [batch["next", "agents", "observation"][b, t] for t in range(T)]
            q_on, q_tg = [], []
            for o in seq:
                td_on = TensorDict({"agents": {"observation": o, "rnn_hidden": h_on}}, [])
                td_tg = TensorDict({"agents": {"observation": o, "rnn_hidden": h_tg}}, [])
                online(td_on), target(td_tg)
                q_on.append(td_on["agents", "action_value"])
                q_tg.append(td_tg["agents", "action_value"])
                if recurrent:
                    h_on, h_tg = td_on["next", "agents", "rnn_hidden"], td_tg["next", "agents", "rnn_hidden"]
            for t in range(T):
                if not batch["collector", "mask"][b, t]:
                    continue
                a = batch["agents", "action"][b, t]
                chosen = q_on[t].gather(-1, a[:, None])
                q_tot = mixes(mix_on, chosen, batch["state"][b, t])
                legal = batch["next", "agents", "action_mask"][b, t]
                if double_q:
                    best = q_on[t + 1].masked_fill(~legal, -float("inf")).argmax(-1, keepdim=True)
                    q_next = q_tg[t + 1].gather(-1, best)
                else:
                    q_next = q_tg[t + 1].masked_fill(~legal, -float("inf")).max(-1, keepdim=True).values
                y = batch["next", "reward"][b, t] + 0.9 * (1 - batch["next", "terminated"][b, t].float()) * mixes(
                    mix_tg, q_next, batch["next", "state"][b, t])
                errors.append((q_tot - y).pow(2).squeeze())
    want = torch.stack(errors).mean()
    assert got.item() == pytest.approx(want.item(), rel=1e-5, abs=1e-6)


def test_loss_trains_only_online_parameters_and_keys_are_configurable():
    net = AgentQNetwork(obs_dim=8, n_actions=4, n_agents=2, hidden_size=16)
    loss = RecurrentQMixerLoss(net, make_mixer("qmix", 2, 6))
    batch = _episode_batch()
    loss(batch)["loss"].backward()
    assert all(p.grad is not None for p in net.parameters())
    assert all(p.grad is None for p in loss.target_local_value_network_params.values(True, True))
    batch.rename_key_(("collector", "mask"), "valid")
    loss.set_keys(mask="valid")
    assert torch.isfinite(loss(batch)["loss"])
    with pytest.raises(NotImplementedError):
        loss.make_value_estimator(ValueEstimators.TDLambda, gamma=0.9)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), eps=st.sampled_from([0.0, 0.5, 1.0]))
def test_greedy_and_epsilon_greedy_never_pick_an_illegal_action(seed, eps):
    g = torch.Generator().manual_seed(seed)
    env = tma.make_env("2s3z", num_envs=16, seed=seed)
    net = AgentQNetwork(env.layout.size, env.n_actions, env.n_agents)
    tenv = team_env(env, net)
    mask = torch.rand(16, 5, 11, generator=g) > 0.6
    mask[torch.arange(16)[:, None], torch.arange(5)[None], torch.randint(11, (16, 5), generator=g)] = True
    td = tenv.reset()
    td["agents", "action_mask"] = mask
    policy = make_team_policy(net)
    explorer = TensorDictSequential(policy, make_exploration(tenv, eps_init=eps, eps_end=eps, annealing_steps=1))
    with set_exploration_type(ExplorationType.RANDOM):
        action = explorer(td.clone())["agents", "action"]
    assert mask.gather(-1, action[..., None]).all()
    action = policy(td.clone())["agents", "action"]
    assert mask.gather(-1, action[..., None]).all()


@settings(max_examples=25, deadline=None)
@given(eps_init=st.sampled_from([1.0, 0.9, 0.3]), eps_end=st.sampled_from([0.05, 0.2, 0.0]),
       annealing=st.sampled_from([1, 7, 1000, 50_000]), frames=st.lists(st.integers(0, 3000), min_size=1, max_size=6))
def test_annealed_egreedy_steps_to_torchrls_bits(eps_init, eps_end, annealing, frames):
    """Its step is TorchRL's EGreedyModule.step, bit for bit, at any batch of frames (through the floor too)."""
    from torchrl.data import Categorical
    from torchrl.modules import EGreedyModule

    kwargs = dict(eps_init=eps_init, eps_end=eps_end, annealing_num_steps=annealing)
    ours, theirs = AnnealedEGreedy(Categorical(5), **kwargs), EGreedyModule(Categorical(5), **kwargs)
    for n in frames:
        ours.step(n)
        theirs.step(n)
        assert ours.eps.dtype == theirs.eps.dtype and ours.eps.item() == theirs.eps.item(), (n, ours.eps, theirs.eps)


def test_team_env_carries_the_gru_state_and_passes_spec_checks():
    env = tma.make_env("3m", num_envs=4, seed=0)
    net = AgentQNetwork(env.layout.size, env.n_actions, env.n_agents)
    tenv = team_env(env, net)
    check_env_specs(tenv)
    td = tenv.rollout(8, make_team_policy(net), break_when_any_done=False)
    hidden = td["agents", "rnn_hidden"]
    assert (hidden[:, 0] == 0).all() and (hidden[:, 1:].abs().sum() > 0)
    # the state used at t+1 is the one the network produced at t
    assert torch.equal(td["agents", "rnn_hidden"][:, 1:], td["next", "agents", "rnn_hidden"][:, :-1])


def test_checkpoint_round_trip_and_mismatch(tmp_path):
    env = tma.make_env("3m", num_envs=2)
    net = AgentQNetwork(env.layout.size, env.n_actions, env.n_agents, hidden_size=32)
    mixer = make_mixer("qmix", env.n_agents, 48)
    path = tmp_path / "team.safetensors"
    save_team(path, net, mixer, map_name="3m", mixer_kind="qmix", state_dim=48, config={"lr": 1e-3})
    team = load_team(path, env=env)
    assert team.metadata["qnet"]["hidden_size"] == 32 and team.metadata["config"] == {"lr": 1e-3}
    assert "torchrl" in team.metadata["versions"]
    for a, b in zip(net.state_dict().values(), team.qnet.state_dict().values()):
        assert torch.equal(a, b)
    for a, b in zip(mixer.state_dict().values(), team.mixer.state_dict().values()):
        assert torch.equal(a, b)
    with pytest.raises(CheckpointMismatchError, match="trained on map '3m'"):
        load_team(path, env=tma.make_env("8m", num_envs=1))
    (tmp_path / "junk.safetensors").write_bytes(b"not a checkpoint")
    with pytest.raises(SafetensorError, match="deserializing header"):
        load_team(tmp_path / "junk.safetensors")
    with pytest.raises(FileNotFoundError):
        load_team(tmp_path / "missing.safetensors")
    assert not list(tmp_path.glob("*.tmp"))


def test_checkpoint_records_its_enemy_ai_and_warns_on_another(tmp_path):
    env = tma.make_env("3m", num_envs=1, enemy_ai="focus")
    net = AgentQNetwork(env.layout.size, env.n_actions, env.n_agents, hidden_size=8)
    mixer = make_mixer("vdn", env.n_agents, 48)
    path = tmp_path / "sticky.safetensors"
    save_team(path, net, mixer, map_name="3m", mixer_kind="vdn", state_dim=48, enemy_ai="sticky")
    with pytest.warns(UserWarning, match="trained against the 'sticky' scripted AI, the env runs 'focus'"):
        load_team(path, env=env)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        team = load_team(path, env=tma.make_env("3m", num_envs=1))  # default: sticky
    assert team.metadata["enemy_ai"] == "sticky"


def _train_config(tmp_path, **overrides):
    base = {"map": "test_3m_vs_2m", "total_steps": 8000, "eval.interval": 4000, "eval.episodes": 200,
            "exploration.anneal_steps": 4000, "output_dir": str(tmp_path), "threads": 1, "env.num_envs": 16,
            "env.rollout_length": 25, "target_update_interval": 100, "eval.stop_win_rate": "null",
            "checkpoint_interval": 4000}
    base.update(overrides)
    return compose_config(ROOT / "recipes" / "config", "train_team", [f"{k}={v}" for k, v in base.items()])


@pytest.fixture(scope="module")
def train_fn():
    tma.register_map(tma.MapSpec("test_3m_vs_2m", allies=("marine",) * 3, enemies=("marine",) * 2,
                                 episode_limit=40, spawn_gap=10.0), overwrite=True)
    from torchrl_marl_attack.training import train_team as train

    return train


def test_qmix_learns_an_easy_map_in_seconds(tmp_path, train_fn):
    from torchrl_marl_attack.evaluation import evaluate
    from torchrl_marl_attack.modules import RandomLegalPolicy

    # held-out battles: best.safetensors was chosen on the 'eval' stream, it is judged on the 'report' one
    env = tma.make_env("test_3m_vs_2m", num_envs=200, seed=0, stream="report")
    random_win = evaluate(env, RandomLegalPolicy(seed=0)).summary()["win_rate"]
    # 16k steps: at 8k the outcome depends on the training battles (seeds 0-3 of the train stream: 26-100%);
    # at 16k seeds 0, 2, 3 reached 100%, 100%, 93%
    summary = train_fn(_train_config(tmp_path, total_steps=16000))
    assert random_win < 0.3
    assert summary["win_rate"] > random_win + 0.4
    team = load_team(tmp_path / "best.safetensors", env=env)
    assert team.metadata["seeds"]["eval"]["stream"] == "eval" and team.metadata["seeds"]["train"]["seed"] == 0
    tenv = team_env(env, team.qnet)
    assert evaluate(tenv, make_team_policy(team.qnet)).summary()["win_rate"] > random_win + 0.4


def test_training_resumes_from_the_saved_step(tmp_path, train_fn):
    train_fn(_train_config(tmp_path, total_steps=4000))
    first = json.loads((tmp_path / "evaluations.json").read_text())
    assert first[-1]["step"] == 4000
    state = torch.load(tmp_path / "last.pt", weights_only=True)
    assert state["step"] == 4000
    train_fn(_train_config(tmp_path, total_steps=8000))
    history = json.loads((tmp_path / "evaluations.json").read_text())
    assert [h["step"] for h in history] == [4000, 8000]
    assert torch.load(tmp_path / "last.pt", weights_only=True)["step"] == 8000
