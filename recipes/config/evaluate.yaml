# Greedy evaluation of a team checkpoint over many parallel battles.
# python recipes/evaluate.py episodes=1000 seed=0      (defaults: the shipped 2s3z team)
checkpoint: pretrained:qmix_2s3z   # or a path to a .safetensors team checkpoint
map: null                          # default: the checkpoint's map
enemy_ai: null                     # sticky | nearest | focus; default: the one the team was trained against
attack: none                       # none | absent (the victim dead from the start: a diagnostic) | direct (the victim's action replaced by the target policy's)
                                   # | perturb (the victim's observation perturbed to lure it into the target)
target: null                       # with attack=direct|perturb: random | lw | qmix_worst | ow | owr
crafter: null                      # with attack=perturb: fgsm | itfgsm | jsma | djsma
crafter_options:                   # see torchrl_marl_attack.attacks.make_crafter
  continuous_only: false           # perturb only the continuous features (the paper's variant)
  theta: 0.5                       # jsma
  thetas: [0.1, 0.3, 0.5, 0.7, 0.9]  # djsma: tried in order, from the clean input each time
  epsilon: 0.5                     # fgsm, itfgsm
  step_size: 0.05                  # itfgsm
  max_iter: null                   # default 20 (jsma, djsma), epsilon/step_size + 1 (itfgsm)
  max_l0: null
  max_l1: null
  max_linf: null
  compile: true                    # fuse jsma's pair search with torch.compile
  on_failure: keep                 # itfgsm/jsma/djsma where the target is not reached: keep (send the last attempt) | clean (send the clean observation)
victim: 0                          # the attacked agent (2s3z: 0 and 1 are the Stalkers)
adversary: null                    # for ow/owr: a .safetensors path or pretrained:NAME (e.g. pretrained:owr_obs_2s3z,
                                   # the paper's: victim's view only); default pretrained:<target>_<map> (view + state)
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
