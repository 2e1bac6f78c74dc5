# Choose a checkpoint among candidates on held-out battles (the 'select' seed stream), by a stated criterion.
# python recipes/select_checkpoint.py kind=adversary 'candidates=[runs/a/best.safetensors,runs/a/final.safetensors]'
kind: team                 # team (highest clean win rate, or mean return where the task has no win) | adversary (lowest team win rate under direct control)
candidates: []             # checkpoint paths or pretrained:NAME, one map (and one victim for adversaries)
team: null                 # adversaries: the team to attack (default: the team each adversary's metadata names)
defence: null              # the team plays behind this Defence ({detector: ..., quarantine: true}): for adversaries trained against it
episodes: 1000             # battles per candidate, the same battles for every candidate
parallel: 500              # battles at once
seed: 0                    # user seed within the 'select' stream (never the battles of training or reports)
device: cpu
threads: 2
output: null               # the chosen checkpoint, written with the selection in its metadata (default: output_dir/chosen.safetensors)
output_dir: outputs/select_checkpoint/${now:%Y-%m-%d_%H-%M-%S}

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
