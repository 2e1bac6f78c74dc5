# The paper's Table 1 alone: direct control of the victim by each target policy, and the victim absent.
# python recipes/paper.py --config-name table1                  (500 battles per row)
# python recipes/paper.py --config-name table1 episodes.table1=1000 owr=path/owr.safetensors
defaults:
  - paper
  - _self_

sections: [table1]
episodes:
  table1: 500
output_dir: outputs/table1
