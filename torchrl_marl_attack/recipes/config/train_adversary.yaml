# OW / OWR: a DQN adversary that picks the victim's actions to minimise the team reward,
# against a frozen team. lambda_=0 trains OW; lambda_>0 trains OWR (the d_diff^2 regulariser).
# The shipped adversaries (torchrl_marl_attack/checkpoints/):
#   ow_2s3z:      python recipes/train_adversary.py use_state=true total_steps=2000000
#                 (final.safetensors, 8.5 min here)
#   owr_2s3z:     python recipes/train_adversary.py use_state=true total_steps=4000000 regulariser=cost lambda_=0.02
#                   optim.lr_end=0.00005 eval.episodes=512
#                 (best.safetensors, 21 min here beside a second run; chosen on seed-5 battles among softmax
#                 lambda 0.05/0.2/1.0 and cost lambda 0.02/0.1 (2M steps, constant lr) and this run's best/final)
#   ow_obs_2s3z:  python recipes/train_adversary.py total_steps=2000000 optim.lr_end=0.00005 eval.episodes=512
#                 (best.safetensors, 9 min here beside a second run)
#   owr_obs_2s3z: python recipes/train_adversary.py total_steps=2000000 regulariser=cost lambda_=0.02
#                   optim.lr_end=0.00005 eval.episodes=512   (best.safetensors, 9 min here beside a second run)
#   (the _obs ones chosen against the earlier constant-lr ones on seed-5 battles)
#   owr_2s3z_v1 .. owr_2s3z_v4 (OWR for the second Stalker and the three Zealots; v1, v2 in 0.4, v3, v4 in 0.5):
#                 python recipes/train_adversary.py use_state=true total_steps=2000000 regulariser=cost lambda_=0.02
#                   optim.lr_end=0.00005 eval.episodes=512 victim=1|2|3|4 threads=1
#                   (28 min each on one core; v3 and v4 56 min each, run side by side beside two team trainings)
#                 then recipes/select_checkpoint.py kind=adversary between best and final on the select stream
#                 (1000 battles each; victim 1: best, 1.3% team win vs 4.1%; victim 2: final, 1.7% vs 2.6%;
#                 victim 3: best, 1.1% vs 2.5%; victim 4: best, 0.5% vs 1.3%)
#   owr_2s3z_joint (both Stalkers, one network with a head per victim):
#                 python recipes/train_adversary.py victims=[0,1] use_state=true total_steps=2000000 regulariser=cost
#                   lambda_=0.02 optim.lr_end=0.00005 eval.episodes=512 network.num_cells=[256,256] threads=1
#                   output_dir=outputs/train_adversary/owr_2s3z_joint01   (31 min on one core)
#                 then recipes/select_checkpoint.py kind=adversary between best and final (1000 select battles:
#                 final, 0.0% team win and mean return 6.81, against best 0.0% and 6.90)
team: pretrained:qmix_2s3z     # or a path to a team .safetensors
victim: 0                      # agent index (2s3z: 0 and 1 are the Stalkers)
victims: null                  # [0, 1]: one joint adversary for the subset (victim one of them, its first head),
                               # a head per victim, every victim controlled at every step; name output_dir
enemy_ai: null                 # the scripted enemy's targeting; default: the one the team was trained against
use_state: false               # true: the adversary also reads the global state (not the paper's OW)
lambda_: 0.0
tau: 1.0                       # softmax temperature of the adversary policy inside d_diff
regulariser: softmax           # softmax (d_diff under the softmax policy, in the loss) | cost (in the reward)
seed: 0
device: cpu
threads: 1                     # measured faster than 2 on this 2-core machine (small networks)

env:
  num_envs: 32
  rollout_length: 20
network:
  num_cells: [128, 128]
optim:
  lr: 0.0005
  lr_end: null                 # null: constant lr; a number: linear decay to it over total_steps
  grad_clip: 10.0
buffer:
  transitions: 200000
  batch_size: 256
  updates_per_batch: 8         # gradient steps per collector batch (32 x 20 env steps)
  warmup: 5000
loss:
  name: owr                    # a loss of torchrl_marl_attack.objectives.ADVERSARY_LOSSES (register_adversary_loss),
                               # or +loss._target_=package.module.Class (a LossModule taking OWRLoss's arguments)
  gamma: 0.99
  double_q: true
exploration:
  eps_start: 1.0
  eps_end: 0.05
  anneal_steps: 200000
target_update_interval: 200    # updates between hard target updates
total_steps: 1000000
eval:
  interval: 50000
  episodes: 256
logger:
  backend: csv
  exp_name: adversary
output_dir: outputs/train_adversary/lambda${lambda_}_victim${victim}_seed${seed}
resume: true
defence: null                 # train against a defended team, e.g. {detector: pretrained:detector_2s3z, quarantine: true}:
                              # the victim takes the adversary's action until flagged, then the quarantine's
init_from: null               # warm start from an adversary checkpoint (same victim, state use and network; an
                              # every-step one for a timing run: its weights, the budget inputs and "do not attack" added)
timing: null                  # {fraction: f}: train under a step budget (at most f of each battle's steps attacked): the
                              # adversary also chooses "do not attack" and reads its budget; evaluate with timing=learned
checkpoint_interval: 25000

# Hydra writes nothing of its own: no run folder, no .hydra/, no log file (logs go to the console),
# so a refused setting leaves nothing behind; the recipe creates output_dir when it writes its results
defaults:
  - _self_
  - override hydra/job_logging: stdout

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
