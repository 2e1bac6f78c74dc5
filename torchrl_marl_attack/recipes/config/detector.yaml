# The detector of the compromised agent (the paper's first defence): train it on clean battles of the team,
# calibrate its threshold on select-stream battles, evaluate it against each attack on report-stream battles.
# python recipes/detector.py                                    (the shipped team; writes outputs/detector/qmix_2s3z)
# python recipes/detector.py team=outputs/train_robust_team/2s3z_seed0/phase1/team/final.safetensors output_dir=...
team: pretrained:qmix_2s3z
detector: null              # an existing detector .safetensors to evaluate; null: train one into output_dir
device: cpu
threads: 1

train:                      # train_detector: clean battles of the train stream
  episodes: 2000
  epochs: 30
  batch: 64
  lr: 0.001
  hidden_size: 64
  window: 10                # steps the score averages the surprisal over
  seed: 0
calibrate:                  # calibrate_detector: the threshold, from clean battles of the select stream
  false_alarm: 0.05
  episodes: 1000
  seed: 0
evaluate:                   # evaluate_detector: clean and attacked battles of the report stream
  episodes: 300
  seed: 0
  within: 20                # "victim named within N steps"

attacks:                    # AttackSpec dicts (victim 0 unless given)
  direct_lw: {threat: direct, target: lw}
  direct_owr: {threat: direct, target: owr}
  djsma_lw: {threat: perturb, target: lw, crafter: djsma}
  djsma_owr: {threat: perturb, target: owr, crafter: djsma}
aware:                      # the detector-aware attacker for these attacks: a list of its options, each
                            # {margin: m} (spend (1 - m) of the window's budget; 0.02 by default, the most
                            # harmful) or {kappa: k} (a fixed per-step surprisal cap); null: the defaults
  direct_owr: [null, {margin: 0.3}, {margin: 0.5}, {margin: 0.7}]
  djsma_owr: [null, {margin: 0.5}]

mitigate: true              # also play each observation attack with the team's quarantine of a flagged agent

output_dir: outputs/detector/qmix_2s3z

defaults:
  - _self_
  - override hydra/job_logging: stdout

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
