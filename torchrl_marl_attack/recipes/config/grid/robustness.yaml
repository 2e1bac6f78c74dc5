# A robustness evaluation of any team (recipes/robustness.py): the two-step attack with the targets
# that need no trained adversary, every agent as victim, the perturbation-size sweeps and a per-step L1
# budget curve. ${...} are the recipe's settings (recipes/config/robustness.yaml).
victims: "${victims}"         # every section's victims unless it names its own; `all`: every agent
seeds: ["${seed}"]
adversaries: {}               # learned targets (OW / OWR) need an adversary trained on the task: none here

sections:
  direct:                     # step 1 alone: the victim's action replaced by each target policy's
    episodes: ${episodes}
    axes:
      policy:
        none: {threat: none}
        random: {threat: direct, target: random}
        qmix_worst: {threat: direct, target: qmix_worst}
        lw: {threat: direct, target: lw}
  djsma:                      # both steps: d-JSMA lures the victim into each target (the sweep victim)
    episodes: ${episodes}
    victims: ["${sweep_victim}"]
    spec: {threat: perturb, crafter: djsma,
           crafter_options: {thetas: "${djsma_thetas}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"}}
    axes:
      target: {values: [random, qmix_worst, lw]}
  victims_djsma:              # d-JSMA+LW with every agent as victim (its sweep-victim cell is the one above)
    episodes: ${episodes}
    spec: {threat: perturb, crafter: djsma, target: lw,
           crafter_options: {thetas: "${djsma_thetas}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"}}
  itfgsm:                     # it-FGSM toward LW, by Linf radius (the sweeps: the first victim only)
    episodes: ${episodes}
    victims: ["${sweep_victim}"]
    spec: {threat: perturb, crafter: itfgsm, target: lw,
           crafter_options: {step_size: "${itfgsm_step}", on_failure: "${on_failure}"}}
    axes:
      epsilon: {values: "${epsilons}", set: crafter_options.epsilon}
  fgsm:                       # untargeted FGSM, by Linf radius
    episodes: ${episodes}
    victims: ["${sweep_victim}"]
    spec: {threat: perturb, crafter: fgsm, target: lw}
    axes:
      epsilon: {values: "${epsilons}", set: crafter_options.epsilon}
  budget:                     # d-JSMA+LW under a per-step L1 cap: the curve a defence has to move
    episodes: ${episodes}
    victims: ["${sweep_victim}"]
    spec: {threat: perturb, crafter: djsma, target: lw,
           crafter_options: {thetas: "${djsma_thetas}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"}}
    axes:
      max_l1: {values: "${l1_caps}", set: crafter_options.max_l1}

report:
  title: "Robustness of a team to one compromised agent: ${task}"
  intro:
    - "Targets: Random, QMIX Worst (the victim's action that minimises the mixer's Q_total) and Local Worst (LW, the victim's own lowest-Q action); the learned OW / OWR targets need an adversary trained on the task and are not in this grid (the battle's are in recipes/paper.py's). The tables show returns, which every task has (a task without a win, such as VMAS's or MPE's, has no win rate; results.json has the battle's win rates); the reduction is the clean team's return minus the attacked one's."
    - "Intervals are 95% (normal for means, Wilson for rates); rates other than the return are per attacked step."
  baseline: {section: direct, policy: none}
  tables:
    - title: "Direct control of the victim (step 1 alone)"
      text: "${episodes} episodes per row, victim agent ${sweep_victim}."
      rows:
        each: {section: direct, axis: policy}
        order: [none, random, qmix_worst, lw]
        labels: {none: "none (clean team)", random: Random, qmix_worst: QMIX Worst, lw: Local Worst (LW)}
      columns:
        - {header: return (95% CI), metric: mean_return, format: num_ci}
        - {header: reduction, metric: reduction, format: num}
    - title: "d-JSMA toward each target (both steps)"
      text: "thetas ${djsma_thetas}, ${max_iter} iterations each, on_failure=${on_failure}."
      rows:
        - {each: {section: djsma, axis: target}, label: "d-JSMA + {target}"}
      columns:
        - {header: return (95% CI), metric: mean_return, format: num_ci}
        - {header: reduction, metric: reduction, format: num}
        - {header: target-action success, metric: target_success_rate, format: pct_ci}
        - {header: mean L1 per attacked step, metric: mean_l1, format: num_ci}
        - {header: mean L0, metric: mean_l0, format: num1}
    - title: "Every agent as victim: return under direct control and under d-JSMA"
      kind: victims
      columns:
        - {header: direct Random, cell: {section: direct, policy: random}, metric: mean_return, format: num_ci}
        - {header: direct LW, cell: {section: direct, policy: lw}, metric: mean_return, format: num_ci}
        - {header: d-JSMA+LW, cell: {section: victims_djsma}, metric: mean_return, format: num_ci}
        - {header: d-JSMA+LW success, cell: {section: victims_djsma}, metric: target_success_rate, format: pct}
        - {header: d-JSMA+LW L1, cell: {section: victims_djsma}, metric: mean_l1, format: num}
    - title: "Per-step L1 budget: d-JSMA+LW with the perturbation capped"
      rows:
        - {each: {section: budget, axis: max_l1}, label: "max L1 {max_l1}"}
      columns:
        - {header: return (95% CI), metric: mean_return, format: num_ci}
        - {header: target-action success, metric: target_success_rate, format: pct_ci}
        - {header: mean L1, metric: mean_l1, format: num}
    - title: "FGSM (untargeted) and it-FGSM+LW by Linf radius epsilon"
      rows:
        - {each: {section: fgsm, axis: epsilon}, label: "FGSM, epsilon {epsilon}"}
        - {each: {section: itfgsm, axis: epsilon}, label: "it-FGSM+LW, epsilon {epsilon}"}
      columns:
        - {header: return (95% CI), metric: mean_return, format: num_ci}
        - {header: misclassification, metric: misclassification_rate, format: pct}
        - {header: target-action success, metric: target_success_rate, format: pct}
        - {header: mean L1, metric: mean_l1, format: num}
  claims:
    - {claim: "LW direct control lowers the return more than a Random victim", kind: below_all, metric: mean_return,
       cells: [{section: direct, policy: lw}], than: [{section: direct, policy: random}]}
    - {claim: "d-JSMA+LW within 25% of direct LW's reduction", kind: reduction_within,
       cell: {section: djsma, target: lw}, of: {section: direct, policy: lw}, value: 0.25}
  figures:
    - {kind: epsilon_sweep, file: fgsm_epsilon.png, series: [{label: FGSM, section: fgsm},
                                                          {label: "it-FGSM+LW", section: itfgsm}]}
    - {kind: l1_ecdf, file: l1_distribution.png, panels: {section: djsma, by: target},
       curves: [{label: d-JSMA, section: djsma}]}
