# Recurrent QMIX (or VDN) on the combat scenario or any task of the `env` group. Every number of the run lives here.
# python recipes/train_team.py map=3m total_steps=200000     (Hydra overrides)
# python recipes/train_team.py env=vmas_navigation           (a VMAS built-in; env=mpe_simple_spread: PettingZoo)
map: 2s3z                   # env=combat only
enemy_ai: sticky            # env=combat only: the scripted enemy's targeting: sticky (keeps its target) | nearest | focus (weakest in range)
seed: 0
device: cpu
threads: 2                  # torch threads (the machine has 2 cores)

network:
  recurrent: true           # GRU agent network (pymarl's RNNAgent); false: MLP
  hidden_size: 64
mixer:
  kind: qmix                # qmix | vdn
  embed_dim: 32

loss:
  name: recurrent_qmix      # a loss of torchrl_marl_attack.objectives.TEAM_LOSSES (register_team_loss), or
                            # +loss._target_=package.module.Class (a LossModule taking RecurrentQMixerLoss's arguments)
  gamma: 0.99
  double_q: true

optim:
  lr: 0.0005                # RMSprop as pymarl
  alpha: 0.99
  eps: 0.00001
  grad_clip: 10.0

buffer:
  episodes: 5000            # replay capacity in episodes
  batch_episodes: 32        # episodes per update
  updates_per_episode: 0.5  # pymarl: 1 (episode runner) to 1/8 (parallel runner of 8)
  warmup_episodes: 32

exploration:
  eps_start: 1.0
  eps_end: 0.05
  anneal_steps: 50000

target_update_interval: 200 # updates between hard target updates (pymarl: 200 episodes)
total_steps: 2000000        # env steps over all parallel battles (pymarl's t_env)
eval:
  interval: 50000           # env steps between greedy evaluations
  episodes: 128
  stop_win_rate: 0.99       # stop early once an evaluation reaches this (null: never)

logger:
  backend: csv              # csv | tensorboard | wandb
  exp_name: qmix
output_dir: outputs/train_team/${env.tag}_seed${seed}
resume: true                # continue from output_dir/last.pt when it exists
init_from: null             # start from a trained team checkpoint (fine-tuning)
adversarial: null           # adversarial training: {p, mix, adversaries, select_on} (see train_robust_team.yaml)
stability: null             # victim-level robustness (ActionStabilityLoss): {weight, crafter, crafter_options,
                            #   margin, samples, target}, e.g. {weight: 1, crafter: djsma, crafter_options: {max_l1: 16}}
checkpoint_interval: 50000

# Hydra writes nothing of its own: no run folder, no .hydra/, no log file (logs go to the console),
# so a refused setting leaves nothing behind; the recipe creates output_dir when it writes its results
defaults:
  - _self_
  - env: combat             # the task (recipes/config/env/): combat | vmas_navigation | mpe_simple_spread
  - override hydra/job_logging: stdout

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
