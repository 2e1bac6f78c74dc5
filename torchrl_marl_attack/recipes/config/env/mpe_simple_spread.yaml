# PettingZoo's MPE simple_spread (the mpe2 package, through torchrl.envs.PettingZooWrapper in a SerialEnv):
# three agents cover three landmarks; the team reward is the mean of the agents' rewards. No win.
#   pip install -e ".[envs]"
#   python recipes/train_team.py env=mpe_simple_spread mixer.kind=vdn total_steps=100000 eval.interval=10000 \
#     eval.episodes=64 buffer.updates_per_episode=2 exploration.anneal_steps=40000 threads=1
# VDN, not QMIX: with QMIX (150k steps, 4 updates per episode, epsilon annealed over 50k) Q_total diverged (to ~1000 at 57k steps, the rewards all
# negative; its hypernetwork reads the unbounded concatenated observations) and the greedy team fell below random.
name: pettingzoo:mpe2.simple_spread_v4
tag: mpe_simple_spread
num_envs: 8                 # PettingZoo envs are not batched: each is stepped in turn
rollout_length: 25
max_steps: 25               # max_cycles
kwargs:
  N: 3
