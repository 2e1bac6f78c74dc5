# Greedy evaluation of a team checkpoint over many parallel battles.
# python recipes/evaluate.py episodes=1000 seed=0      (defaults: the shipped 2s3z team)
checkpoint: pretrained:qmix_2s3z   # or a path to a .safetensors team checkpoint
map: null                          # default: the checkpoint's map
episodes: 1000
parallel: 1000                     # battles run at once (<= episodes)
seed: 0
device: cpu
threads: 2
output_dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}

hydra:
  run:
    dir: ${output_dir}
  output_subdir: null
  job:
    chdir: false
