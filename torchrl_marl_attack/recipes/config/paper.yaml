# The paper end to end: every table and figure of the two-step attack on 2s3z.
# The grid and its report are declared in grid/paper.yaml; the settings below fill it in.
# python recipes/paper.py                              (shipped team and adversaries)
# python recipes/paper.py --config-name paper_quick    (a few minutes' look: few battles per cell)
# python recipes/paper.py retrain=true                 (train the team and every adversary first: hours)
team: pretrained:qmix_2s3z   # or a team .safetensors
ow: null                     # OW adversary (.safetensors or pretrained:NAME); default: the shipped ow_2s3z
owr: null                    # OWR adversary; default: the shipped owr_2s3z (both read the victim's view and the state)
ow_obs: null                 # default: the shipped ow_obs_2s3z (the victim's view only, as the paper's)
owr_obs: null                # default: the shipped owr_obs_2s3z
retrain: false               # true: train the team, then every adversary the grid needs (settings: grid/paper.yaml)
train_missing: false         # true: train the per-victim adversaries neither shipped nor given (about 25-60 min each
                             # on one core; settings: grid/paper.yaml's adversaries), then run the grid
retrain_team: []             # overrides of recipes/config/train_team.yaml, e.g. [total_steps=500000]
retrain_adversary: []        # overrides of recipes/config/train_adversary.yaml (every adversary trained)
victim: 0                    # the attacked agent of the tables (2s3z: 0 and 1 are the Stalkers)
victims_all: all             # the per-victim table's victims (a list, or all)
victim_targets: [lw, owr]    # the per-victim table's targets (direct control and d-JSMA)
seed: 0
device: cpu
threads: 1                   # torch threads per cell (two one-thread workers beat one two-thread process here)
launcher: local              # local (cells on this machine) | ray (a Ray task per cell; pip install -e ".[ray]")
workers: null                # launcher local: cells run in this many processes at once (threads each);
                             # null: this machine's CPUs over threads (at most 8), 1 on a GPU
ray_address: null            # ray: null starts or joins a local Ray; auto or ray://host:10001 reaches a cluster
figures: true
sections: null               # a list: run only these sections of the grid (the report keeps the tables they fill)

episodes:                    # battles per cell (the paper: 500 for Table 1, 100 for the others)
  table1: 1000
  table2: 500
  sweep: 200
  continuous: 500
targets: [lw, ow, owr, ow_obs, owr_obs]  # Table 2's target policies
thetas: [0.1, 0.5, 0.9, 2.0] # Table 2's fixed JSMA steps (the paper's three, and d-JSMA's largest)
djsma_thetas: [0.1, 0.3, 0.5, 0.7, 0.9, 1.2, 1.6, 2.0]  # d-JSMA's schedule (features lie in [-1, 1])
on_failure: clean            # targeted crafters (it-FGSM, JSMA, d-JSMA) send the clean view where they missed the target
max_iter: 40                 # JSMA iterations per attempt (per theta for d-JSMA)
epsilons: [0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 1.0]  # the FGSM / it-FGSM sweep
itfgsm_step: 0.05
sweep_targets: [lw, ow]      # it-FGSM's targets in the sweep (FGSM is untargeted)
compile: true                # fuse JSMA's pair search with torch.compile
gif: true                    # animated battles, clean and under d-JSMA+OWR
output_dir: outputs/paper

# Hydra writes nothing of its own: no run folder, no .hydra/, no log file (logs go to the console),
# so a refused setting leaves nothing behind; the recipe creates output_dir when it writes its results
defaults:
  - grid: paper
  - _self_
  - override hydra/job_logging: stdout

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
