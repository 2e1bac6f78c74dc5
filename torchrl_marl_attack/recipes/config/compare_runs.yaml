# The cells of several finished grid runs side by side (recipes/compare_runs.py).
runs: null                  # {column label: output_dir of a finished grid}
metric: win_rate            # a summary field of the cells (rates get their 95% interval)
title: null
output: null                # a Markdown file to write (atomically); null: print only

defaults:
  - _self_
  - override hydra/job_logging: stdout

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
