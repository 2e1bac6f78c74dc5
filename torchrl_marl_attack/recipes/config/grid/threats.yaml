# Threat models of step 2 on the battle (recipes/robustness.py --config-name threats): the same d-JSMA and
# it-FGSM with the attacker's access to the victim's network reduced from white box to queries, to none
# (transfer from a surrogate). ${...} are the recipe's settings (recipes/config/threats.yaml).
victims: "${victims}"
seeds: ["${seed}"]
adversaries:
  owr: {policy: owr, shipped: owr}
  ow_budget: {policy: ow, checkpoint: "${budget_adversary}"}   # trained under the 25% step budget (timing: learned)
  owr_joint: {policy: owr, checkpoint: "${joint_adversary}"}   # one network for both Stalkers (victims [0, 1])

sections:
  clean:
    episodes: ${episodes}
    spec: {threat: none}
  white_box:                  # the paper's attacker: gradients of the victim's own network
    episodes: ${episodes}
    spec: {threat: perturb, crafter: djsma,
           crafter_options: {thetas: "${djsma_thetas}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"}}
    axes:
      target: {values: [lw, owr]}
  white_box_itfgsm:
    episodes: ${episodes}
    spec: {threat: perturb, crafter: itfgsm, target: lw,
           crafter_options: {epsilon: "${itfgsm_epsilon}", step_size: "${itfgsm_step}", on_failure: "${on_failure}"}}
  queries:                    # the victim's Q-values only: SPSA estimates, queries counted (no cap)
    episodes: ${episodes}
    spec: {threat: perturb, crafter: djsma, access: queries,
           crafter_options: {thetas: "${query_thetas}", max_iter: "${query_max_iter}", on_failure: "${on_failure}"},
           access_options: {estimator: spsa, directions: "${spsa_directions}", reuse: "${reuse}",
                            fd_step: "${fd_step}"}}
    axes:
      target: {values: [lw, owr]}
  queries_chosen:             # d-JSMA+OWR with the SPSA directions chosen on the select stream (tools/query_directions.py)
    episodes: ${episodes_queries_chosen}
    spec: {threat: perturb, crafter: djsma, target: owr, access: queries,
           crafter_options: {thetas: "${query_thetas}", max_iter: "${query_max_iter}", on_failure: "${on_failure}"},
           access_options: {estimator: spsa, directions: "${spsa_directions_chosen}", reuse: "${reuse}",
                            fd_step: "${fd_step}"}}
  queries_itfgsm:
    episodes: ${episodes}
    spec: {threat: perturb, crafter: itfgsm, target: lw, access: queries,
           crafter_options: {epsilon: "${itfgsm_epsilon}", step_size: "${itfgsm_step}", on_failure: "${on_failure}"},
           access_options: {estimator: spsa, directions: "${spsa_directions}", reuse: 1, fd_step: "${fd_step}"}}
  query_budget:               # d-JSMA+OWR under a cap on the queries of each attacked step
    episodes: ${episodes_curve}
    spec: {threat: perturb, crafter: djsma, target: owr, access: queries,
           crafter_options: {thetas: "${query_thetas}", max_iter: "${query_max_iter}", on_failure: "${on_failure}"},
           access_options: {estimator: spsa, directions: "${spsa_directions}", reuse: "${reuse}",
                            fd_step: "${fd_step}"}}
    axes:
      max_queries: {values: "${query_budgets}", set: access_options.max_queries}
  zoo:                        # coordinate-wise estimates (ZOO) instead of SPSA's random directions
    episodes: ${episodes_curve}
    spec: {threat: perturb, crafter: djsma, target: owr, access: queries,
           crafter_options: {thetas: "${query_thetas}", max_iter: "${query_max_iter}", on_failure: "${on_failure}"},
           access_options: {estimator: zoo, reuse: "${reuse}", fd_step: "${fd_step}"}}
  transfer:                   # crafted on the surrogate, sent to the real victim
    episodes: ${episodes}
    spec: {threat: perturb, crafter: djsma, access: transfer,
           crafter_options: {thetas: "${djsma_thetas}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"},
           access_options: {surrogate: "${surrogate}"}}
    axes:
      target: {values: [lw, owr]}
  transfer_itfgsm:
    episodes: ${episodes}
    spec: {threat: perturb, crafter: itfgsm, target: lw, access: transfer,
           crafter_options: {epsilon: "${itfgsm_epsilon}", step_size: "${itfgsm_step}", on_failure: "${on_failure}"},
           access_options: {surrogate: "${surrogate}"}}
  budget_l1:                  # white-box d-JSMA under a per-step cap on the perturbation: the curve a defence has to move
    episodes: ${episodes_budget}
    spec: {threat: perturb, crafter: djsma,
           crafter_options: {thetas: "${djsma_thetas}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"}}
    axes:
      target: {values: [lw, owr]}
      cap: {values: "${l1_caps}", set: crafter_options.max_l1}
  budget_l1_jsma:             # JSMA (fixed theta) and it-FGSM under the same L1 caps
    episodes: ${episodes_budget}
    spec: {threat: perturb, crafter: jsma,
           crafter_options: {theta: "${jsma_theta}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"}}
    axes:
      target: {values: [lw, owr]}
      cap: {values: "${l1_caps_none}", set: crafter_options.max_l1}
  budget_l1_itfgsm:
    episodes: ${episodes_budget}
    spec: {threat: perturb, crafter: itfgsm,
           crafter_options: {epsilon: "${itfgsm_epsilon}", step_size: "${itfgsm_step}", on_failure: "${on_failure}"}}
    axes:
      target: {values: [lw, owr]}
      cap: {values: "${l1_caps_none}", set: crafter_options.max_l1}
  budget_l0:
    episodes: ${episodes_budget}
    spec: {threat: perturb, crafter: djsma,
           crafter_options: {thetas: "${djsma_thetas}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"}}
    axes:
      target: {values: [lw, owr]}
      cap: {values: "${l0_caps}", set: crafter_options.max_l0}
  budget_linf:
    episodes: ${episodes_budget}
    spec: {threat: perturb, crafter: djsma,
           crafter_options: {thetas: "${djsma_thetas}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"}}
    axes:
      target: {values: [lw, owr]}
      cap: {values: "${linf_caps}", set: crafter_options.max_linf}
  budget_l0_jsma:             # JSMA (fixed theta) and it-FGSM under the same L0 and Linf caps
    episodes: ${episodes_budget}
    spec: {threat: perturb, crafter: jsma,
           crafter_options: {theta: "${jsma_theta}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"}}
    axes:
      target: {values: [lw, owr]}
      cap: {values: "${l0_caps}", set: crafter_options.max_l0}
  budget_linf_jsma:
    episodes: ${episodes_budget}
    spec: {threat: perturb, crafter: jsma,
           crafter_options: {theta: "${jsma_theta}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"}}
    axes:
      target: {values: [lw, owr]}
      cap: {values: "${linf_caps}", set: crafter_options.max_linf}
  budget_l0_itfgsm:
    episodes: ${episodes_budget}
    spec: {threat: perturb, crafter: itfgsm,
           crafter_options: {epsilon: "${itfgsm_epsilon}", step_size: "${itfgsm_step}", on_failure: "${on_failure}"}}
    axes:
      target: {values: [lw, owr]}
      cap: {values: "${l0_caps}", set: crafter_options.max_l0}
  budget_linf_itfgsm:
    episodes: ${episodes_budget}
    spec: {threat: perturb, crafter: itfgsm,
           crafter_options: {epsilon: "${itfgsm_epsilon}", step_size: "${itfgsm_step}", on_failure: "${on_failure}"}}
    axes:
      target: {values: [lw, owr]}
      cap: {values: "${linf_caps}", set: crafter_options.max_linf}
  several_direct:             # direct control of the first k agents (0, 1: the Stalkers), each toward its own target
    episodes: ${episodes}
    spec: {threat: direct}
    axes:
      # owr: each victim's shipped OWR adversary; qmix_worst_joint: QMIX Worst over the subset's joint action
      # (exact up to 256 joint actions: k <= 2 here; coordinate descent above)
      target: {values: [lw, owr, qmix_worst_joint]}
      k:
        "1": {victims: [0]}
        "2": {victims: [0, 1]}
        "3": {victims: [0, 1, 2]}
        "4": {victims: [0, 1, 2, 3]}
        "5": {victims: [0, 1, 2, 3, 4]}
  several_djsma:              # white-box d-JSMA on both Stalkers
    episodes: ${episodes_curve}
    spec: {threat: perturb, crafter: djsma, victims: [0, 1],
           crafter_options: {thetas: "${djsma_thetas}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"}}
    axes:
      target: {values: [lw, owr, qmix_worst_joint]}
  several_joint:              # both Stalkers, the joint adversary (one network, a head per victim) picking both targets
    episodes: ${episodes_joint}
    spec: {threat: direct, target: owr_joint, victims: [0, 1]}
  several_joint_djsma:
    episodes: ${episodes_joint_djsma}
    spec: {threat: perturb, crafter: djsma, target: owr_joint, victims: [0, 1],
           crafter_options: {thetas: "${djsma_thetas}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"}}
  timing_direct:              # direct control by OWR on at most a fraction of each battle's steps
    episodes: ${episodes}
    spec: {threat: direct, target: owr}
    axes:
      rule:
        gap: {timing: gap, timing_options: {threshold: "${gap_threshold}"}}
        advantage: {timing: advantage, timing_options: {threshold: "${advantage_threshold}"}}
        random: {timing: random}
      fraction: {values: "${step_fractions}", set: timing_options.fraction}
  timing_learned_direct:      # direct control by an adversary trained under the budget: "do not attack" among its actions
    episodes: ${episodes}
    spec: {threat: direct, target: ow_budget, timing: learned, timing_options: {fraction: 0.25}}
  timing_djsma:               # white-box d-JSMA+OWR on at most 25% of each battle's steps
    episodes: ${episodes}
    spec: {threat: perturb, crafter: djsma, target: owr, timing_options: {fraction: 0.25},
           crafter_options: {thetas: "${djsma_thetas}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"}}
    axes:
      rule:
        gap: {timing: gap, timing_options: {threshold: "${gap_threshold}"}}
        advantage: {timing: advantage, timing_options: {threshold: "${advantage_threshold}"}}
        learned: {timing: learned, target: ow_budget}
        random: {timing: random}

report:
  title: "Threat models of step 2: white box, queries only, transfer (${task})"
  intro:
    - "White box: the attacker reads the victim's network and its gradient (the paper's). Queries: it may ask the victim's Q-values for inputs of its choice, never the gradient; d-JSMA and it-FGSM run on finite-difference estimates (SPSA: random +-1 directions; ZOO: coordinate-wise), every network evaluation counted per attacked step (an answer it already has is free). Transfer: it knows nothing of the victim's network and crafts on a surrogate team trained by the same recipe with another seed; the crafter's success is the surrogate's, the target-action success the real victim's."
    - "The query-only d-JSMA takes fewer, larger steps (thetas ${query_thetas}, ${query_max_iter} iterations each, one SPSA estimate of ${spsa_directions} directions serving ${reuse} iterations) than the white-box one (thetas ${djsma_thetas}, ${max_iter} iterations): every iteration costs the query-only attacker an estimate. The target policies read the team's clean Q-values in every access (LW needs the victim's Q-values, which a query-only attacker has; OWR only the victim's observation and the state)."
    - "Victim agent ${sweep_victim}; intervals are 95% (Wilson for rates, normal for means); rates other than the win rate are per attacked step."
  baseline: {section: clean}
  tables:
    - title: "d-JSMA and it-FGSM by the attacker's access to the victim"
      rows:
        - {label: "clean team", cell: {section: clean}}
        - {each: {section: white_box, axis: target}, label: "white box: d-JSMA + {target}"}
        - {label: "white box: it-FGSM + lw", cell: {section: white_box_itfgsm}}
        - {each: {section: queries, axis: target}, label: "queries (SPSA): d-JSMA + {target}"}
        - {label: "queries (SPSA, ${spsa_directions_chosen} directions, ${episodes_queries_chosen} battles): d-JSMA + owr", cell: {section: queries_chosen}}
        - {label: "queries (SPSA): it-FGSM + lw", cell: {section: queries_itfgsm}}
        - {label: "queries (ZOO): d-JSMA + owr", cell: {section: zoo}}
        - {each: {section: transfer, axis: target}, label: "transfer: d-JSMA + {target}"}
        - {label: "transfer: it-FGSM + lw", cell: {section: transfer_itfgsm}}
      columns:
        - {header: win rate (95% CI), metric: win_rate, format: pct_ci}
        - {header: target-action success (victim), metric: target_success_rate, format: pct}
        - {header: crafter success (on what it crafted), metric: crafter_success_rate, format: pct}
        - {header: mean L1, metric: mean_l1, format: num}
        - {header: L1 where changed, metric: mean_l1_changed, format: num}
        - {header: queries per attacked step, metric: mean_queries, format: num}
    - title: "Query budget: d-JSMA+OWR with at most N queries per attacked step"
      text: "${episodes_curve} battles per row; the uncapped row is the queries table's."
      rows:
        - {each: {section: query_budget, axis: max_queries}, label: "at most {max_queries} queries"}
        - {label: "no cap", cell: {section: queries, target: owr}}
      columns:
        - {header: win rate (95% CI), metric: win_rate, format: pct_ci}
        - {header: target-action success, metric: target_success_rate, format: pct_ci}
        - {header: queries per attacked step, metric: mean_queries, format: num}
        - {header: most in one step, metric: max_queries, format: num}
        - {header: queries per success, metric: queries_per_success, format: num}
        - {header: mean L1, metric: mean_l1, format: num}
    - title: "Per-step budget curves: white-box d-JSMA, JSMA and it-FGSM under an L1, L0 or Linf cap"
      text: "${episodes_budget} battles per row; the uncapped d-JSMA rows are the first table's (${episodes} battles)."
      rows:
        - {each: {section: budget_l1, axis: [target, cap]}, label: "d-JSMA + {target}, L1 <= {cap}"}
        - {each: {section: budget_l1_jsma, axis: [target, cap]}, label: "JSMA + {target}, L1 <= {cap}"}
        - {each: {section: budget_l1_itfgsm, axis: [target, cap]}, label: "it-FGSM + {target}, L1 <= {cap}"}
        - {each: {section: budget_l0, axis: [target, cap]}, label: "d-JSMA + {target}, L0 <= {cap}"}
        - {each: {section: budget_linf, axis: [target, cap]}, label: "d-JSMA + {target}, Linf <= {cap}"}
        - {each: {section: budget_l0_jsma, axis: [target, cap]}, label: "JSMA + {target}, L0 <= {cap}"}
        - {each: {section: budget_linf_jsma, axis: [target, cap]}, label: "JSMA + {target}, Linf <= {cap}"}
        - {each: {section: budget_l0_itfgsm, axis: [target, cap]}, label: "it-FGSM + {target}, L0 <= {cap}"}
        - {each: {section: budget_linf_itfgsm, axis: [target, cap]}, label: "it-FGSM + {target}, Linf <= {cap}"}
      columns:
        - {header: win rate (95% CI), metric: win_rate, format: pct_ci}
        - {header: target-action success, metric: target_success_rate, format: pct}
        - {header: mean L1, metric: mean_l1, format: num}
        - {header: mean L0, metric: mean_l0, format: num1}
        - {header: mean Linf, metric: mean_linf, format: num}
    - title: "Several victims: the first k agents attacked every step, each toward its own target"
      text: "Agents 0 and 1 are the Stalkers; OWR: each victim's own shipped adversary (trained alone, not jointly); OWR joint: one adversary trained for both (${joint_adversary}: a head per victim, a joint action worth the sum of its heads). d-JSMA rows: ${episodes_curve} battles (OWR joint: ${episodes_joint_djsma}), both Stalkers; L1 summed over the victims."
      rows:
        - {each: {section: several_direct, axis: [target, k]}, label: "direct {target}, k = {k}"}
        - {cell: {section: several_joint}, label: "direct owr joint, k = 2"}
        - {each: {section: several_djsma, axis: target}, label: "d-JSMA + {target}, k = 2"}
        - {cell: {section: several_joint_djsma}, label: "d-JSMA + owr joint, k = 2"}
      columns:
        - {header: win rate (95% CI), metric: win_rate, format: pct_ci}
        - {header: reward, metric: mean_return, format: num}
        - {header: reduction, metric: reduction, format: num}
        - {header: every victim on target, metric: target_success_rate, format: pct}
        - {header: mean L1 (all victims), metric: mean_l1, format: num}
    - title: "A budget of attacked steps: OWR on at most a fraction of each battle's steps"
      text: "gap: attack where the victim's Q-value gap over its legal actions is at least ${gap_threshold} (the strategically-timed rule); advantage: attack where the every-step OWR adversary values its target above the victim's own action (its \"do not attack\") by at least ${advantage_threshold} (chosen on the select stream by tools/timing_threshold.py); learned: an adversary trained under the budget (its actions the victim's plus \"do not attack\", its budget in its input; ${budget_adversary}); random: with probability the fraction; all never above the fraction of a battle's steps so far."
      rows:
        - {each: {section: timing_direct, axis: [rule, fraction]}, label: "direct control, {rule}, at most {fraction}"}
        - {label: "direct control, learned (trained under the budget), at most 0.25", cell: {section: timing_learned_direct}}
        - {each: {section: timing_djsma, axis: rule}, label: "d-JSMA (white box), {rule}, at most 0.25"}
      columns:
        - {header: win rate (95% CI), metric: win_rate, format: pct_ci}
        - {header: reward, metric: mean_return, format: num}
        - {header: reduction, metric: reduction, format: num}
        - {header: steps attacked, metric: attacked_step_fraction, format: pct}
        - {header: most in one battle, metric: max_battle_attacked_fraction, format: pct}
  claims:
    - {claim: "query-only d-JSMA+OWR leaves the team at most 5%", kind: at_most, cell: {section: queries_chosen},
       metric: win_rate, value: 0.05}
    - {claim: "query-only d-JSMA+OWR asks at most 200 queries per attacked step on average", kind: at_most,
       cell: {section: queries_chosen}, metric: mean_queries, value: 200}
  figures:
    - {kind: budget_curve, file: l1_budget.png, x: mean_l1, xlabel: "mean L1 per attacked step",
       series: [{label: "d-JSMA+LW, L1 cap", section: budget_l1, target: lw},
                {label: "d-JSMA+OWR, L1 cap", section: budget_l1, target: owr}]}
    - {kind: budget_curve, file: query_budget.png, x: mean_queries, xlabel: "queries per attacked step (mean)",
       series: [{label: "d-JSMA+OWR, SPSA, capped", section: query_budget},
                {label: "no cap", section: queries, target: owr}]}
