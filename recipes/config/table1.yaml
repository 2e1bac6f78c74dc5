# The paper's Table 1: the victim directly controlled by each target policy.
# python recipes/table1.py episodes=500
checkpoint: pretrained:qmix_2s3z
ow: null                    # OW adversary (.safetensors); default: the shipped ow_2s3z (view + state)
owr: null                   # OWR adversary; default: the shipped owr_2s3z (view + state)
ow_obs: null                # default: the shipped ow_obs_2s3z (the victim's view only, as the paper's)
owr_obs: null               # default: the shipped owr_obs_2s3z
victim: 0
episodes: 500
parallel: 500
seed: 0
device: cpu
threads: 2
output_dir: outputs/table1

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
