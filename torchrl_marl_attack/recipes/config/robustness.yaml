# The robustness report of any team checkpoint (recipes/robustness.py): the grid and report of
# grid/robustness.yaml on the task the team was trained on (the battle, a VMAS built-in, a PettingZoo env).
#   python recipes/robustness.py team=outputs/train_team/vmas_navigation_seed0/best.safetensors
team: ???                    # a team .safetensors (train one: recipes/train_team.py env=...), pretrained:NAME, or a team
                             # card (.yaml: {factory, weights, task}) of a TorchRL module trained elsewhere
defence: null                # the team's defence at execution in every cell: {detector: <path or pretrained:NAME>,
                             # quarantine: true|false} (quarantine: a flagged agent acts by the monitor's prediction)
task: ${team}                # the report's title (set by the recipe to the team's task)
victims: all                 # every agent as victim in the direct and d-JSMA tables (or a list)
sweep_victim: 0              # the victim of the sweeps (FGSM, it-FGSM, L1 budget)
seed: 0
episodes: 500                # episodes per cell
djsma_thetas: [0.1, 0.5, 1.0, 2.0]  # d-JSMA's steps, tried in turn from the clean view (unbounded features: larger ones)
max_iter: 20
on_failure: clean
compile: false               # JSMA's compiled pair search pays on the battle's 96 features; small tasks run eager
epsilons: [0.1, 0.5, 1.0]
itfgsm_step: 0.05
l1_caps: [1.0, 2.0, 4.0, null]   # null: no cap
device: cpu
threads: 1                   # torch threads per cell (per worker process)
launcher: local              # local | ray
workers: null                # launcher local: cells run in this many processes at once (threads each);
                             # null: this machine's CPUs over threads (at most 8), 1 on a GPU
ray_address: null
figures: true
sections: null               # a list: run only these sections of the grid (the report keeps the tables they fill)
output_dir: ???              # where REPORT.md, results.json, the figures and the cells go

defaults:
  - grid: robustness
  - _self_
  - override hydra/job_logging: stdout

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
