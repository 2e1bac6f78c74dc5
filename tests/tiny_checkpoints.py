"""Tiny untrained checkpoints and settings shared by the grid and paper tests."""

import torchrl_marl_attack as tma
from torchrl_marl_attack.modules import AgentQNetwork, make_mixer
from torchrl_marl_attack.pretrained import make_adversary_network, save_adversary, save_team

#: paper-grid overrides that make every cell a few battles
TINY = ["targets=[lw,owr,owr_obs]", "episodes.table1=3", "episodes.table2=2", "episodes.sweep=2",
        "episodes.continuous=2", "thetas=[0.5]", "djsma_thetas=[0.3,0.9]", "max_iter=4", "epsilons=[0.3]",
        "sweep_targets=[lw]", "compile=false", "gif=false", "threads=1"]


def tiny_checkpoints(tmp_path, map_name="3m"):
    """A random team of ``map_name`` and its four victim-0 adversaries (ow, owr, ow_obs, owr_obs), as files."""
    env = tma.make_env(map_name, num_envs=1)
    state_dim = env.observation_spec["state"].shape[-1]
    team = tmp_path / f"team_{map_name}.safetensors"
    save_team(team, AgentQNetwork(env.layout.size, env.n_actions, env.n_agents),
              make_mixer("qmix", env.n_agents, state_dim), map_name=map_name, mixer_kind="qmix", state_dim=state_dim)
    advs = {}
    for name, lam, state in (("ow", 0.0, state_dim), ("owr", 0.05, state_dim), ("ow_obs", 0.0, 0),
                             ("owr_obs", 0.05, 0)):
        advs[name] = tmp_path / f"{name}_{map_name}.safetensors"
        net = make_adversary_network(env.layout.size, env.n_actions, [16], state_dim=state)
        save_adversary(advs[name], net, map_name=map_name, victim=0, obs_dim=env.layout.size,
                       n_actions=env.n_actions, num_cells=[16], lambda_=lam, team=str(team), state_dim=state)
    return team, advs
