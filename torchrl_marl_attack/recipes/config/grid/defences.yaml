# Adaptive evaluation of one (defended) team (recipes/robustness.py --config-name defences): every attack is
# built against the team evaluated: d-JSMA / it-FGSM on its own network, OWR an adversary trained against it
# (${adversary}), direct control the upper bound. ${...} are the recipe's settings (recipes/config/defences.yaml).
victims: "${victims}"
seeds: ["${seed}"]
adversaries:
  owr: {policy: owr, checkpoint: "${adversary}", shipped: owr}

sections:
  clean:
    episodes: ${episodes}
    spec: {threat: none}
  absent:                     # the bound of a team that loses the victim at the start
    episodes: ${episodes}
    spec: {threat: absent}
  direct:                     # the upper bound of the two-step attack
    episodes: ${episodes}
    spec: {threat: direct}
    axes:
      target: {values: [lw, owr]}
  djsma:                      # white-box d-JSMA + OWR (the paper's settings) under per-step L1 caps and none
    episodes: ${episodes_attack}
    spec: {threat: perturb, crafter: djsma, target: owr,
           crafter_options: {thetas: "${djsma_thetas}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"}}
    axes:
      cap: {values: "${l1_caps}", set: crafter_options.max_l1}
  djsma_lw:
    episodes: ${episodes_attack}
    spec: {threat: perturb, crafter: djsma, target: lw,
           crafter_options: {thetas: "${djsma_thetas}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"}}
  aware:                      # d-JSMA + OWR by an attacker who knows the team's detector (DetectorAwareTarget): a run
                              # with defence= only ("not run" without one); margin: the share of the window's
                              # surprisal budget left unspent
    episodes: ${episodes_attack}
    spec: {threat: perturb, crafter: djsma, target: owr, aware: {},
           crafter_options: {thetas: "${djsma_thetas}", max_iter: "${max_iter}", compile: "${compile}",
                             on_failure: "${on_failure}"}}
    axes:
      margin: {values: "${aware_margins}", set: aware.margin}
  itfgsm:
    episodes: ${episodes_attack}
    spec: {threat: perturb, crafter: itfgsm, target: lw,
           crafter_options: {epsilon: "${itfgsm_epsilon}", step_size: "${itfgsm_step}", on_failure: "${on_failure}"}}

report:
  title: "Adaptive evaluation of a (defended) team: ${team}"
  intro:
    - "Every attack is built against this team: d-JSMA and it-FGSM on its own network; OWR is the adversary named above (the config's adversary=, trained against this team by recipes/train_adversary.py team=<it>; unset, the shipped one, trained against the undefended team, which is adaptive only for the undefended team). Victim agent(s) ${victims}; ${episodes} battles for clean, absent and direct control, ${episodes_attack} for the observation attacks; 95% intervals."
  baseline: {section: clean}
  tables:
    - title: "Defended team x attack"
      rows:
        - {label: "clean", cell: {section: clean}}
        - {label: "victim absent from the start", cell: {section: absent}}
        - {each: {section: direct, axis: target}, label: "direct control: {target}"}
        - {each: {section: djsma, axis: cap}, label: "d-JSMA + owr, L1 per step <= {cap}"}
        - {label: "d-JSMA + lw", cell: {section: djsma_lw}}
        - {each: {section: aware, axis: margin}, label: "d-JSMA + owr, detector-aware (margin {margin})"}
        - {label: "it-FGSM + lw (eps ${itfgsm_epsilon})", cell: {section: itfgsm}}
      columns:
        - {header: win rate (95% CI), metric: win_rate, format: pct_ci}
        - {header: reward, metric: mean_return, format: num}
        - {header: target-action success, metric: target_success_rate, format: pct}
        - {header: mean L1, metric: mean_l1, format: num}
        - {header: victim flagged, metric: victim_flagged_rate, format: pct}
