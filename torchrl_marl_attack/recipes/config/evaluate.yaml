# Greedy evaluation of a team checkpoint over many parallel battles.
# python recipes/evaluate.py episodes=1000 seed=0      (defaults: the shipped 2s3z team)
checkpoint: pretrained:qmix_2s3z   # or a path to a .safetensors team checkpoint
map: null                          # default: the checkpoint's map
enemy_ai: null                     # sticky | nearest | focus; default: the one the team was trained against
attack: none                       # none | absent (the victim dead from the start: a diagnostic) | direct (the victim's action replaced by the target policy's)
                                   # | perturb (the victim's observation perturbed to lure it into the target)
target: null                       # with attack=direct|perturb: random | lw | qmix_worst | ow | owr
crafter: null                      # with attack=perturb: fgsm | itfgsm | jsma | djsma
crafter_options:                   # null: the crafter's default (torchrl_marl_attack.attacks.CRAFTER_OPTIONS, the one place
                                   # for them); an option the chosen crafter does not take is refused before any battle
  continuous_only: null            # all: perturb only the continuous features (the paper's variant); default false
  theta: null                      # jsma: the fixed step (default 0.5)
  thetas: null                     # djsma: tried in order, from the clean input each time (default 0.1 ... 0.9)
  keep: null                       # djsma: first (the lowest theta that succeeds, default) | cheapest (smallest L1)
  epsilon: null                    # fgsm, itfgsm (default 0.5)
  step_size: null                  # itfgsm (default 0.05)
  max_iter: null                   # jsma, djsma (default 20), itfgsm (default epsilon/step_size + 1)
  max_l0: null                     # all: budgets per attacked step, never exceeded
  max_l1: null
  max_linf: null
  on_failure: null                 # itfgsm/jsma/djsma where the target is not reached: keep (send the last attempt, default)
                                   # | clean (send the clean observation)
compile: true                      # jsma, djsma: fuse the pair search with torch.compile (the crafters' own default is false)
victim: 0                          # the attacked agent (2s3z: 0 and 1 are the Stalkers)
adversary: null                    # for ow/owr: a .safetensors path or pretrained:NAME (e.g. pretrained:owr_obs_2s3z,
                                   # the paper's: victim's view only); default pretrained:<target>_<map> (view + state)
defence: null                      # the team's defence at execution: {detector: <path or pretrained:NAME>, quarantine: true|false}
episodes: 1000
parallel: 1000                     # battles run at once (<= episodes)
seed: 0                            # user seed within the stream below
stream: report                     # report (every figure shown) | select | eval | train: see torchrl_marl_attack.seeding
device: cpu
threads: 2
output_dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}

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
