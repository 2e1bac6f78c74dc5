# The cells of several finished grid runs side by side (recipes/compare_runs.py).
runs: null                  # {column label: output_dir of a finished grid}
metric: win_rate            # a summary field of the cells (rates get their 95% interval)
title: null
note: null                  # a paragraph under the page's header (output only): where the runs come from
note_file: null             # ... or read from this file (a long paragraph, past Hydra's override syntax)
output: null                # a Markdown page to write (atomically; its header names this command); null: print the table

defaults:
  - _self_
  - override hydra/job_logging: stdout

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
