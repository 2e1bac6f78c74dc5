# Adaptive evaluation of a team, defended or not (recipes/robustness.py --config-name defences): clean, victim
# absent, direct control (LW, OWR), white-box d-JSMA + LW / OWR under per-step L1 caps (8.33 = the paper's mean L1
# of d-JSMA+OWR; null = no cap), it-FGSM. The OWR adversary must be one trained against the team evaluated:
#   python recipes/train_adversary.py team=<defended team> use_state=true total_steps=2000000 regulariser=cost \
#       lambda_=0.02 optim.lr_end=0.00005 eval.episodes=512 threads=1 output_dir=...   (the shipped OWR's recipe)
#   python recipes/robustness.py --config-name defences team=<defended team> adversary=<its OWR> output_dir=...
# A defence at execution (the detector and its quarantine) is trained against with train_adversary.py defence=...:
#   python recipes/robustness.py --config-name defences 'defence={detector: pretrained:detector_2s3z, quarantine: true}' \
#       adversary=pretrained:owr_2s3z_quarantine output_dir=outputs/defences/quarantine
team: pretrained:qmix_2s3z
defence: null                # the team's defence at execution in every cell: {detector: <path or pretrained:NAME>,
                             # quarantine: true|false} (quarantine: a flagged agent acts by the monitor's prediction)
adversary: null              # the OWR adversary trained against ${team}; null: the shipped one (the undefended team's)
task: ${team}
victims: [0]
seed: 0
episodes: 500                # battles for clean, absent, direct control
episodes_attack: 200         # battles per observation-attack cell
djsma_thetas: [0.1, 0.3, 0.5, 0.7, 0.9, 1.2, 1.6, 2.0]
max_iter: 40
on_failure: clean
compile: true
l1_caps: [8.33, 16.0, 30.0, null]
aware_margins: [0.02, 0.5]   # the detector-aware attacker's unspent share of the window budget (defended runs)
itfgsm_epsilon: 0.5
itfgsm_step: 0.05
device: cpu
threads: 1
launcher: local
workers: null                # launcher local: cells run in this many processes at once (threads each);
                             # null: this machine's CPUs over threads (at most 8), 1 on a GPU
ray_address: null
figures: true
sections: null
output_dir: ???

defaults:
  - grid: defences
  - _self_
  - override hydra/job_logging: stdout

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
