# Adversarial team training, every agent a potential adversary, alternating with the adversaries (ATLA):
# the paper's second defence (torchrl_marl_attack/training/robust.py says what each phase does).
# python recipes/train_robust_team.py                                   (these defaults)
# python recipes/train_robust_team.py adversarial.p=0.3 adversarial.mix.owr=0 atla.phases=1   # LW only
# Everything of train_team.yaml applies (network, loss, buffer, eval, ...); the differences are below.
defaults:
  - train_team
  - _self_

init_from: pretrained:qmix_2s3z   # phase 0 fine-tunes the shipped team (null: from scratch)
optim:
  lr: 0.0001                      # fine-tuning: 40k-step trials kept the clean win higher than at 0.0005
exploration:
  eps_start: 0.2                  # a trained team: little random exploration is needed
  eps_end: 0.05
  anneal_steps: 100000
eval:
  stop_win_rate: null             # never stop early: the attacked score is still moving
  episodes: 128

adversarial:
  p: 0.5                          # probability that a training battle has an agent under attack, in [0, 1]
  mix: {lw: 1.0, owr: 1.0}        # attack weights over random | lw | ow | owr (one learned kind at most; 0 drops one:
                                  # adversarial.mix.owr=0; +adversarial.mix.random=1 adds one)
  adversaries: null               # {agent: checkpoint} for the learned kind; null: the shipped owr_2s3z[_vK]
  select_on: mean                 # best.safetensors on: clean (win rate) | mean (of clean and attacked)

atla:
  phases: 2                       # team phase, adversary phase, team phase, ...
  team_steps: 300000              # env steps per team phase
  adversary_steps: 300000         # env steps per agent's adversary per phase (warm start from the last one)
  adversary_overrides:            # the adversary phases' train_adversary.yaml settings (the shipped OWR's)
    - use_state=true
    - regulariser=cost
    - lambda_=0.02
    - optim.lr_end=0.00005
    - eval.episodes=128
    - threads=1
    - exploration.eps_start=0.2

output_dir: outputs/train_robust_team/${map}_seed${seed}
