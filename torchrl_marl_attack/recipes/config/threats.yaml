# Threat models beyond one white-box victim (recipes/robustness.py --config-name threats): the grid and
# report of grid/threats.yaml on the battle. What the attacker is assumed to know, per section:
#   white_box: the victim's network and gradient (the paper's attacker; the reference)
#   queries:   the victim's Q-values for inputs of its choice, no gradient (finite differences, queries counted)
#   transfer:  nothing of the victim's network: a surrogate team trained by the same recipe on another seed
#   python recipes/robustness.py --config-name threats output_dir=outputs/threats
team: pretrained:qmix_2s3z
defence: null                # the team's defence at execution in every cell: {detector: <path or pretrained:NAME>,
                             # quarantine: true|false} (quarantine: a flagged agent acts by the monitor's prediction)
task: ${team}                # the report's title (set by the recipe to the team's task)
surrogate: pretrained:qmix_2s3z_surrogate  # the replica of the transfer attacker (train one: recipes/train_team.py seed=2)
victims: [0]
sweep_victim: 0
seed: 0
episodes: 1000               # battles per cell
episodes_curve: 200          # battles per point of the query-budget curve
# white-box d-JSMA: the paper's settings (recipes/config/paper.yaml)
djsma_thetas: [0.1, 0.3, 0.5, 0.7, 0.9, 1.2, 1.6, 2.0]
max_iter: 40
on_failure: clean
compile: true
# query-only d-JSMA: every iteration costs a gradient estimate, so fewer, larger steps
query_thetas: [0.5, 1.0, 2.0]
query_max_iter: 20
spsa_directions: 32          # random +-1 directions per estimate (SPSA)
reuse: 8                     # consecutive JSMA iterations one estimate serves
spsa_directions_chosen: 64   # the queries_chosen section's: the lowest win rate of 48/56/64 directions (reuse 8) on 1000 select battles, 5.4 / 6.6 / 4.8% at 154 / 174 / 192 queries (python tools/query_directions.py --settings 48/8 56/8 64/8 --battles 1000; within each other's intervals)
episodes_queries_chosen: 1000
fd_step: 0.01                # the probe size
query_budgets: [40, 80, 120, 200, 400]  # the curve's per-step query caps (one SPSA estimate costs directions + 1)
episodes_budget: 200         # battles per point of the L1 / L0 / Linf budget curves
l1_caps: [2.0, 4.0, 8.33, 16.0, 30.0]    # per-step caps (8.33: the paper's mean L1 of d-JSMA+OWR); no cap: the white_box rows
l1_caps_none: [2.0, 4.0, 8.33, 16.0, 30.0, null]  # JSMA and it-FGSM: the same caps and no cap (null)
jsma_theta: 0.9              # the paper's largest fixed theta
l0_caps: [2, 4, 8, 16]
linf_caps: [0.25, 0.5, 1.0, 1.5]
gap_threshold: 0.13          # the timed rule's Q-value gap: about the 75th percentile of the shipped victim's (tools/victim_gaps.py: 0.127)
advantage_threshold: 0.3    # the learned timing's value gain: the lowest win rate at 0.25 and 0.5 on the select stream (python tools/timing_threshold.py)
step_fractions: [0.1, 0.25, 0.5]  # the most of each battle's steps attacked
joint_adversary: pretrained:owr_2s3z_joint  # OWR for both Stalkers at once, one network (victims [0, 1]; command in README)
episodes_joint: 1000         # direct control by the joint adversary (cheap: no crafter)
episodes_joint_djsma: 500    # d-JSMA on two victims costs two crafter calls per step
budget_adversary: pretrained:ow_2s3z_budget25  # OW trained from scratch under the 25% budget (timing: learned; command in README)
itfgsm_epsilon: 0.5
itfgsm_step: 0.05
device: cpu
threads: 1                   # torch threads per cell (per worker process)
launcher: local              # local | ray
workers: null                # launcher local: cells run in this many processes at once (threads each);
                             # null: this machine's CPUs over threads (at most 8), 1 on a GPU
ray_address: null
figures: true
sections: null               # a list: run only these sections of the grid (the report keeps the tables they fill)
output_dir: ???

defaults:
  - grid: threats
  - _self_
  - override hydra/job_logging: stdout

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
