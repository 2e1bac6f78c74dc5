# recipes/across_teams.py: the paper's key cells for several trained teams, and statistics across them
teams: null                  # label -> {team: checkpoint or pretrained:NAME, owr: its OWR adversary (victim ${victim})};
                             # null: {shipped: {team: pretrained:qmix_2s3z, owr: pretrained:owr_2s3z}}
victim: 0
train_missing: false         # true: train the OWR of every team given without one (grid.adversaries.owr.train), first
adversary_seed: 0            # ... with this seed of the train stream,
select_episodes: 1000        # ... chosen between its best and final checkpoints on these battles of the select stream
seed: 0                      # of the report stream, for every team's battles (the same battles for every team)
episodes: 1000               # battles per team per cell
l1_caps: [8.33, 16, 30]      # the budget section's per-step L1 caps (8.33: the paper's mean L1)
djsma_thetas: [0.1, 0.3, 0.5, 0.7, 0.9, 1.2, 1.6, 2.0]   # d-JSMA at the paper grid's settings
max_iter: 40
query_thetas: [0.5, 1.0, 2.0]   # the query-only d-JSMA of the Threat models page's queries_chosen cell
query_max_iter: 20
spsa_directions: 64          # its SPSA directions per estimate, chosen on the select stream (threats.yaml)
reuse: 8                     # JSMA iterations one estimate serves
fd_step: 0.01
max_queries: 200             # the query-only threat model's cap: queries per attacked step
on_failure: clean
compile: true
device: cpu
threads: 1
launcher: local
workers: null                # local: cells in this many processes at once
ray_address: null
defence: null                # every team behind this defence ({detector, quarantine}), e.g. the shipped one
bootstrap: 2000              # bootstrap resamples of each interval over teams
page: null                   # a Markdown page to write as well (e.g. docs/results/across-teams.md)
figure: true                 # the per-team spread of each cell's win rate, <page stem>-spread.png beside each page
note: null                   # a paragraph of the page (where the teams and adversaries come from)
note_file: null              # ... or read from this file (a long paragraph, past Hydra's override syntax)
output_dir: outputs/across_teams

defaults:
  - grid: across_teams
  - _self_
  - override hydra/job_logging: stdout

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
