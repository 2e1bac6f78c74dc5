# PettingZoo's MPE simple_spread (the mpe2 package, through torchrl.envs.PettingZooWrapper in a SerialEnv):
# three agents cover three landmarks; the team reward is the mean of the agents' rewards. No win.
#   pip install -e ".[envs]"; python recipes/train_team.py env=mpe_simple_spread
name: pettingzoo:mpe2.simple_spread_v4
tag: mpe_simple_spread
num_envs: 8                 # PettingZoo envs are not batched: each is stepped in turn
rollout_length: 25
max_steps: 25               # max_cycles
kwargs:
  N: 3
