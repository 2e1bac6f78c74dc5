# VMAS's navigation (torchrl.envs.VmasEnv, discrete actions): three agents, each to its own goal, a shared
# reward (VMAS's shaping towards the goals, minus collisions). No win: the metrics are returns.
#   python recipes/train_team.py env=vmas_navigation total_steps=375000 eval.interval=25000 eval.episodes=128 \
#     buffer.updates_per_episode=1 threads=1
# (the README's team: started with total_steps=600000, stopped at its 350k checkpoint once the greedy return
# had stayed at about 3.0 since 150k, resumed to 375k; a resume reseeds the collector's envs, so an
# uninterrupted run differs in its battles), then recipes/select_checkpoint.py kind=team between best and final
name: vmas:navigation
tag: vmas_navigation
num_envs: 64
rollout_length: 25
max_steps: 100              # VMAS's max_steps: the episode limit
kwargs:
  n_agents: 3
