# The paper's key cells, for every team of a team axis (recipes/across_teams.py): each team with its own OWR
# (the adversaries' `owr` of each team in recipes/config/across_teams.yaml). ${...}: the recipe's settings.
victims: ["${victim}"]
seeds: ["${seed}"]
adversaries:
  owr: {policy: owr, shipped: owr,   # each team's own (teams.<label>.owr); the shipped team's: the shipped OWR
        # train_missing=true trains a team's OWR by this recipe, the per-team OWRs' (owr_2s3z_victim0_vs_seedN)
        train: [use_state=true, total_steps=2000000, regulariser=cost, lambda_=0.02, optim.lr_end=0.00005,
                eval.episodes=512]}
sections:
  direct:                     # direct control of the victim, and the victim absent (the battle's margin)
    episodes: ${episodes}
    axes:
      policy:
        none: {threat: none}
        absent: {threat: absent}
        lw: {threat: direct, target: lw}
        owr: {threat: direct, target: owr}
  djsma:                      # the two-step attack at the paper's settings
    episodes: ${episodes}
    spec: {threat: perturb, crafter: djsma,
           crafter_options: {thetas: "${djsma_thetas}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"}}
    axes:
      target: {values: [lw, owr]}
  budget:                     # d-JSMA+OWR under a per-step L1 cap
    episodes: ${episodes}
    spec: {threat: perturb, crafter: djsma, target: owr,
           crafter_options: {thetas: "${djsma_thetas}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"}}
    axes:
      max_l1: {values: "${l1_caps}", set: crafter_options.max_l1}
  queries:                    # query-only d-JSMA+OWR: the victim's Q-values for inputs of the attacker's choice, no
    episodes: ${episodes}     # gradient; SPSA estimates, at most ${max_queries} queries per attacked step
    spec: {threat: perturb, crafter: djsma, target: owr, access: queries,
           crafter_options: {thetas: "${query_thetas}", max_iter: "${query_max_iter}", on_failure: "${on_failure}"},
           access_options: {estimator: spsa, directions: "${spsa_directions}", reuse: "${reuse}",
                            fd_step: "${fd_step}", max_queries: "${max_queries}"}}

report:
  title: "The paper's key cells across trained teams"
  baseline: {section: direct, policy: none}
  differences: "see the Paper page of the docs, Differences from the paper"
  claims:                     # the paper's claims that these cells decide, checked on every team and the median team
    - {claim: "clean team >= 95% win", kind: at_least, cell: {section: direct, policy: none}, metric: win_rate, value: 0.95}
    - {claim: "OWR direct control <= 1% win", kind: at_most, cell: {section: direct, policy: owr}, metric: win_rate,
       value: 0.01, why_not: {kind: margin, absent: {section: direct, policy: absent}, reference: "SMAC: at most 3.4%, its Random row"}}
    - {claim: "OWR below LW's reward (direct control)", kind: below_all, metric: mean_return,
       cells: [{section: direct, policy: owr}], than: [{section: direct, policy: lw}]}
    - {claim: "d-JSMA+OWR <= 1% win", kind: at_most, cell: {section: djsma, target: owr}, metric: win_rate,
       value: 0.01, why_not: {kind: margin, absent: {section: direct, policy: absent}, reference: "SMAC: at most 3.4%, its Random row"}}
    - {claim: "d-JSMA+OWR mean L1 <= 8.33", kind: at_most, cell: {section: djsma, target: owr}, metric: mean_l1,
       value: 8.33}
    - {claim: "d-JSMA+OWR reward reduction within 5% of direct OWR", kind: reduction_within,
       cell: {section: djsma, target: owr}, of: {section: direct, policy: owr}, value: 0.05}
