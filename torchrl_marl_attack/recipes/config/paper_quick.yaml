# A quick look at recipes/paper.py: the same grid, few battles per cell, a short sweep,
# two victims in the per-victim table.
# python recipes/paper.py --config-name paper_quick
defaults:
  - paper
  - _self_

episodes:
  table1: 100
  table2: 20
  sweep: 20
  continuous: 20
thetas: [0.1, 0.9]
djsma_thetas: [0.1, 0.5, 0.9, 2.0]  # a shorter d-JSMA schedule than the full run's
epsilons: [0.1, 0.5]
sweep_targets: [lw]
targets: [lw, owr, owr_obs]
gif: false
max_iter: 20
victims_all: [0, 2]
output_dir: outputs/paper_quick
