# VMAS's navigation (torchrl.envs.VmasEnv, discrete actions): three agents, each to its own goal, a shared
# reward (VMAS's shaping towards the goals, minus collisions). No win: the metrics are returns.
#   python recipes/train_team.py env=vmas_navigation
name: vmas:navigation
tag: vmas_navigation
num_envs: 64
rollout_length: 25
max_steps: 100              # VMAS's max_steps: the episode limit
kwargs:
  n_agents: 3
