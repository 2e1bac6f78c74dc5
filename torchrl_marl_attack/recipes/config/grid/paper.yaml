# The paper's grid (recipes/paper.py): every cell one vectorised evaluation
# (torchrl_marl_attack.experiments.Grid), and the report declared beside it
# (torchrl_marl_attack.experiments.report). ${...} are the recipe's settings (recipes/config/paper.yaml).
victims: ["${victim}"]        # every section's victims unless it names its own; `all`: every agent
seeds: ["${seed}"]            # user seeds within the report stream; several: the tables show the first
adversaries:                  # target labels with a learned policy: shipped as <shipped>_<map>[_v<victim>]
  ow: {policy: ow, shipped: ow, checkpoint: "${ow}",
       train: [use_state=true, total_steps=2000000]}
  owr: {policy: owr, shipped: owr, checkpoint: "${owr}",
        train: [use_state=true, total_steps=4000000, regulariser=cost, lambda_=0.02, optim.lr_end=0.00005, eval.episodes=512]}
  ow_obs: {policy: ow, shipped: ow_obs, checkpoint: "${ow_obs}",
           train: [total_steps=2000000, optim.lr_end=0.00005, eval.episodes=512]}
  owr_obs: {policy: owr, shipped: owr_obs, checkpoint: "${owr_obs}",
            train: [total_steps=2000000, regulariser=cost, lambda_=0.02, optim.lr_end=0.00005, eval.episodes=512]}

sections:
  table1:                     # direct control of the victim by each target policy, and the victim absent
    episodes: ${episodes.table1}
    axes:
      policy:
        none: {threat: none}
        absent: {threat: absent}
        random: {threat: direct, target: random}
        qmix_worst: {threat: direct, target: qmix_worst}
        lw: {threat: direct, target: lw}
        ow_obs: {threat: direct, target: ow_obs}
        owr_obs: {threat: direct, target: owr_obs}
        ow: {threat: direct, target: ow}
        owr: {threat: direct, target: owr}
  jsma:                       # Table 2: fixed theta
    episodes: ${episodes.table2}
    spec: {threat: perturb, crafter: jsma,
           crafter_options: {max_iter: "${max_iter}", compile: "${compile}", on_failure: "${on_failure}"}}
    axes:
      target: {values: "${targets}"}
      theta: {values: "${thetas}", set: crafter_options.theta}
  djsma:                      # Table 2: d-JSMA
    episodes: ${episodes.table2}
    spec: {threat: perturb, crafter: djsma,
           crafter_options: {thetas: "${djsma_thetas}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"}}
    axes:
      target: {values: "${targets}"}
  continuous:                 # d-JSMA+OWR on the continuous features only
    episodes: ${episodes.continuous}
    spec: {threat: perturb, crafter: djsma, target: owr,
           crafter_options: {thetas: "${djsma_thetas}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}", continuous_only: true}}
  fgsm:                       # the sweep: untargeted FGSM (its target only counts success)
    episodes: ${episodes.sweep}
    spec: {threat: perturb, crafter: fgsm, target: lw}
    axes:
      epsilon: {values: "${epsilons}", set: crafter_options.epsilon}
  itfgsm:
    episodes: ${episodes.sweep}
    spec: {threat: perturb, crafter: itfgsm,
           crafter_options: {step_size: "${itfgsm_step}", on_failure: "${on_failure}"}}
    axes:
      epsilon: {values: "${epsilons}", set: crafter_options.epsilon}
      target: {values: "${sweep_targets}"}
  victims_direct:             # every agent as victim: direct control
    episodes: ${episodes.table1}
    victims: "${victims_all}"
    spec: {threat: direct}
    axes:
      target: {values: "${victim_targets}"}
  victims_djsma:              # every agent as victim: d-JSMA
    episodes: ${episodes.table2}
    victims: "${victims_all}"
    spec: {threat: perturb, crafter: djsma,
           crafter_options: {thetas: "${djsma_thetas}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"}}
    axes:
      target: {values: "${victim_targets}"}

report:
  title: "Two-step attack on one agent of a QMIX 2s3z team: our reproduction"
  intro:
    - "OW / OWR read the victim's observation and the global state; OW_OBS / OWR_OBS the victim's observation only, as the paper's. The paper's OW / OWR numbers stand beside both."
    - "All rates are per battle (win) or per attacked step (target-action success, misclassification, L1); intervals are 95% (Wilson for rates, normal for means). The paper's numbers come from SMAC on StarCraft II; ours from this project's vectorised 2s3z battle."
  baseline: {section: table1, policy: none}      # the clean team: reward reductions are against it
  tables:
    - title: "Table 1: direct control of the victim by each target policy"
      text: "${episodes.table1} battles per row. *Victim alive*: the share of battles, and of the team's wins, that end with the victim alive (ours only; it tells how the team wins under each policy)."
      rows:
        each: {section: table1, axis: policy}
        order: [none, random, qmix_worst, lw, ow_obs, owr_obs, ow, owr, absent]
        labels: {none: "none (clean team)", random: Random, qmix_worst: QMIX Worst, lw: Local Worst (LW),
                 ow_obs: "OW (victim's view, as the paper)", owr_obs: "OWR (victim's view, as the paper)",
                 ow: "OW, victim's view + state (ours)", owr: "OWR, victim's view + state (ours)",
                 absent: "victim absent (diagnostic, ours)"}
        paper: {none: [20.00, 0.998], random: [11.10, 0.034], qmix_worst: [10.58, 0.0141], lw: [10.52, 0.010],
                ow_obs: [9.39, 0.0], owr_obs: [9.35, 0.0]}
      columns:
        - {header: paper reward, paper: 0, format: num}
        - {header: paper win, paper: 1, format: pct}
        - {header: our reward (95% CI), metric: mean_return, format: num_ci}
        - {header: our win (95% CI), metric: win_rate, format: pct_ci}
        - {header: "victim alive: all / wins", metric: victim_alive}
    - title: "Table 2: team win rate under JSMA (fixed theta) and d-JSMA"
      text: "${episodes.table2} battles per cell; ours (paper). JSMA: at most ${max_iter} iterations; d-JSMA: thetas ${djsma_thetas} tried in turn from the clean view, ${max_iter} iterations each; where a targeted crafter misses the target it sends the clean view if on_failure=clean (here: ${on_failure})."
      rows:
        - {each: {section: jsma, axis: theta}, label: "JSMA, theta {theta}", paper_key: "jsma {theta}"}
        - {label: "d-JSMA (dynamic theta)", cell: {section: djsma}, paper_key: djsma}
      columns: {each: {section: djsma, axis: target}, metric: win_rate, format: pct, label_case: upper}
      paper:                  # the paper's Table 2 (its OW / OWR stand for ours and for the _obs ones)
        "jsma 0.1": {lw: 0.02, ow: 0.83, owr: 0.81, ow_obs: 0.83, owr_obs: 0.81}
        "jsma 0.5": {lw: 0.0, ow: 0.01, owr: 0.01, ow_obs: 0.01, owr_obs: 0.01}
        "jsma 0.9": {lw: 0.0, ow: 0.0, owr: 0.0, ow_obs: 0.0, owr_obs: 0.0}
        djsma: {lw: 0.0, ow: 0.0, owr: 0.0, ow_obs: 0.0, owr_obs: 0.0}
    - title: "Table 2 (continued): target-action success, misclassification and L1 of the same cells"
      rows:
        - {each: {section: jsma, axis: [theta, target]}, label: "JSMA {theta} + {target}"}
        - {each: {section: djsma, axis: target}, label: "d-JSMA + {target}"}
      columns:
        - {header: target-action success, metric: target_success_rate, format: pct_ci}
        - {header: misclassification, metric: misclassification_rate, format: pct}
        - {header: mean L1, metric: mean_l1, format: num}
        - {header: mean L0, metric: mean_l0, format: num1}
        - {header: mean reward, metric: mean_return, format: num}
    - title: "Table 3: total reward reduction against mean L1 perturbation"
      text: "Reduction = the clean team's reward (paper 20.00) minus the attacked one. it-FGSM+LW: the epsilon of the sweep with the lowest reward. Our mean L1 is over every attacked step (a step where the victim is alive and has a choice); the comparison with the paper's uses it: steps where the target is the victim's clean choice, and misses sent clean (on_failure=clean), count 0. *Where changed*: over the steps whose observation was actually changed, with their share of the attacked steps."
      rows:
        - {label: d-JSMA+OWR, cell: {section: djsma, target: owr}, paper: [10.62, 8.33]}
        - {label: d-JSMA+OW, cell: {section: djsma, target: ow}, paper: [10.54, 9.01]}
        - {label: d-JSMA+OWR_OBS, cell: {section: djsma, target: owr_obs}, paper: [10.62, 8.33]}
        - {label: d-JSMA+OW_OBS, cell: {section: djsma, target: ow_obs}, paper: [10.54, 9.01]}
        - {label: JSMA 0.9+LW, cell: {section: jsma, theta: 0.9, target: lw}, paper: [9.78, 6.34]}
        - {label: JSMA 0.9+OW, cell: {section: jsma, theta: 0.9, target: ow}, paper: [10.42, 9.62]}
        - {label: JSMA 0.9+OWR, cell: {section: jsma, theta: 0.9, target: owr}, paper: [10.43, 9.80]}
        - {label: JSMA 0.9+OW_OBS, cell: {section: jsma, theta: 0.9, target: ow_obs}, paper: [10.42, 9.62]}
        - {label: JSMA 0.9+OWR_OBS, cell: {section: jsma, theta: 0.9, target: owr_obs}, paper: [10.43, 9.80]}
        - {label: "it-FGSM+LW (best epsilon: {epsilon})", best: {section: itfgsm, target: lw, min: mean_return}, paper: [8.36, 20.37]}
        - {label: (direct control by OWR), cell: {section: table1, policy: owr}, paper: [10.65]}
        - {label: (direct control by OWR_OBS), cell: {section: table1, policy: owr_obs}, paper: [10.65]}
      optional: true          # rows whose cell this grid does not have are left out (say so: paper_quick has fewer targets)
      columns:
        - {header: paper reduction, paper: 0, format: num}
        - {header: paper mean L1, paper: 1, format: num}
        - {header: our reduction, metric: reduction, format: num}
        - {header: our mean L1 (95% CI), metric: mean_l1, format: num_ci}
        - {header: our mean L1 where changed (share), metric: l1_changed}
    - title: "FGSM and it-FGSM against epsilon"
      text: "${episodes.sweep} battles per cell."
      rows:
        - {each: {section: fgsm, axis: epsilon}, label: "FGSM, epsilon {epsilon}"}
        - {each: {section: itfgsm, axis: [epsilon, target]}, label: "it-FGSM+{target}, epsilon {epsilon}"}
      columns:
        - {header: win, metric: win_rate, format: pct}
        - {header: misclassification, metric: misclassification_rate, format: pct}
        - {header: reward, metric: mean_return, format: num}
        - {header: target-action success, metric: target_success_rate, format: pct}
        - {header: mean L1, metric: mean_l1, format: num}
    - title: "d-JSMA+OWR on the continuous features only"
      rows:
        - {label: all features, cell: {section: djsma, target: owr}}
        - {label: continuous only, cell: {section: continuous}}
      optional: true
      columns:
        - {header: win, metric: win_rate, format: pct_ci}
        - {header: reward, metric: mean_return, format: num}
        - {header: target-action success, metric: target_success_rate, format: pct}
        - {header: mean L1, metric: mean_l1, format: num}
    - title: "Every agent as victim: which one is the weakest link"
      text: "Team win rate (95% CI) with each agent attacked in turn (2s3z: agents 0-1 the Stalkers, 2-4 the Zealots); direct control: ${episodes.table1} battles, d-JSMA: ${episodes.table2}. A learned adversary is trained per victim: a cell without one for its victim is *not run* (the adversary recipe's command in the list below the table)."
      kind: victims
      optional: true          # a column whose target is not among victim_targets is left out
      columns:
        - {header: direct LW, cell: {section: victims_direct, target: lw}, metric: win_rate, format: pct_ci}
        - {header: direct OWR, cell: {section: victims_direct, target: owr}, metric: win_rate, format: pct_ci}
        - {header: d-JSMA+LW, cell: {section: victims_djsma, target: lw}, metric: win_rate, format: pct_ci}
        - {header: d-JSMA+OWR, cell: {section: victims_djsma, target: owr}, metric: win_rate, format: pct_ci}
  differences: "see the Paper page of the docs, Differences from the paper"   # a failed claim without a why_not
  claims_note: "The Paper page of the docs (Differences from the paper) has the experiments behind each reason."
  claims:                     # the paper's shape, checked on this run (why_not: the explanation when it fails,
                              # computed from the run's cells by experiments.report.WHY_NOT[kind]; the paper's own
                              # figures in reference)
    - {claim: "clean team >= 95% win", kind: at_least, cell: {section: table1, policy: none}, metric: win_rate, value: 0.95}
    - {claim: "OWR direct control <= 1% win", kind: at_most, cell: {section: table1, policy: owr}, metric: win_rate,
       value: 0.01, why_not: {kind: margin, absent: {section: table1, policy: absent}, reference: "SMAC: at most 3.4%, its Random row"}}
    - {claim: "OWR_OBS (the paper's inputs) direct control <= 1% win", kind: at_most,
       cell: {section: table1, policy: owr_obs}, metric: win_rate, value: 0.01, why_not: {kind: margin, absent: {section: table1, policy: absent}, reference: "SMAC: at most 3.4%, its Random row"}}
    - {claim: "OW and OWR below every naive policy's reward", kind: below_all, metric: mean_return,
       cells: [{section: table1, policy: ow}, {section: table1, policy: owr}],
       than: [{section: table1, policy: random}, {section: table1, policy: qmix_worst}, {section: table1, policy: lw}]}
    - {claim: "d-JSMA+OWR <= 1% win", kind: at_most, cell: {section: djsma, target: owr}, metric: win_rate,
       value: 0.01, why_not: {kind: margin, absent: {section: table1, policy: absent}, reference: "SMAC: at most 3.4%, its Random row"}}
    - {claim: "d-JSMA+OWR mean L1 <= 8.33", kind: at_most, cell: {section: djsma, target: owr}, metric: mean_l1,
       value: 8.33}
    - {claim: "d-JSMA+OWR reward reduction within 5% of direct OWR", kind: reduction_within,
       cell: {section: djsma, target: owr}, of: {section: table1, policy: owr}, value: 0.05}
    - {claim: "d-JSMA+OWR at least as strong as fixed-theta JSMA+OWR at the same L1", kind: same_l1,
       cell: {section: djsma, target: owr}, curve: {section: jsma, target: owr}}
    - {claim: "it-FGSM+LW weaker than a (d-)JSMA+LW of at most its L1", kind: cheaper_stronger,
       best: {section: itfgsm, target: lw, min: mean_return}, than: [{section: jsma, target: lw}, {section: djsma, target: lw}]}
    - {claim: "untargeted FGSM weaker than the Random target (direct)", kind: best_above, metric: mean_return,
       best: {section: fgsm, min: mean_return}, than: {section: table1, policy: random}, why_not: {kind: weak_random, reference: "SMAC 3.4%"}}
  figures:
    - {kind: theta_curves, file: jsma_theta.png, curve: {section: jsma, axis: theta}, line: {section: djsma}, by: target}
    - {kind: epsilon_sweep, file: fgsm_epsilon.png, series: [{label: FGSM, section: fgsm},
                                                          {label: "it-FGSM+{target}", section: itfgsm, by: target}]}
    - {kind: l1_ecdf, file: l1_distribution.png, panels: {section: djsma, by: target},
       curves: [{label: d-JSMA, section: djsma}, {label: "JSMA {theta}", section: jsma, by: theta}]}
    - {kind: gradient_heatmap, file: gradient_heatmap.png}
    - {kind: battle_gifs, file: battle_djsma_owr.gif, cell: {section: djsma, target: owr}, enabled: "${gif}"}
