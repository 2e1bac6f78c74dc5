# Greedy evaluation of a team checkpoint over many parallel battles.
# python recipes/evaluate.py episodes=1000 seed=0      (defaults: the shipped 2s3z team)
checkpoint: pretrained:qmix_2s3z   # or a path to a .safetensors team checkpoint
map: null                          # default: the checkpoint's map
attack: none                       # none | direct (the victim's action replaced by the target policy's)
target: null                       # with attack=direct: random | lw | qmix_worst | ow | owr
victim: 0                          # the attacked agent (2s3z: 0 and 1 are the Stalkers)
adversary: null                    # for ow/owr: a .safetensors path; default pretrained:<target>_<map>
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
