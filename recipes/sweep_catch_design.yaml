# A wandb grid over the catch's design (issue 26; docs/catch_design.md, eighth round): each
# point is `hmpc check-scenarios` (the base recipe below) on the validation arms, with the
# grid's `env.` keys as simulator overrides (the keys of check-scenarios' --set).
#   hmpc sweep recipes/sweep_catch_design.yaml
# writes one report per point and summary.md (every point's shares) to outputs/catch_design/.
# full_arm's side of the same designs is a copy with `scenarios: [full_arm]`, `horizons: [20]`
# and without `env.start_offset` (the lower start is the catch's). Parameter names hold dots,
# so --set reaches only the undotted ones (`--set parameters.count.value=5`).
name: catch-design
description: the catch and full_arm criteria of issue 26 over the grasp's hold
project: hmpc
method: grid
metric: {name: catch/oracle 0.20 s/success, goal: maximize}
parameters:
  recipe: {value: recipes/check_scenarios.yaml}
  list: {value: validation}             # never the evaluation arms while designing
  scenarios: {value: [catch]}
  oracle: {value: true}
  horizons: {value: [20, 1]}            # 0.2 and 0.01 s
  jitter_repeats: {value: 1}
  out: {value: outputs/catch_design.json}   # reports in outputs/catch_design/
  # The ridge: one finger over the fist's front, its centre 1 cm below the fist's
  env.participant.fingers: {value: 1}
  env.participant.finger_radius: {value: 0.015}
  env.participant.finger_wrap: {value: 3.14}
  env.participant.finger_lift: {value: -0.01}
  env.start_offset: {value: [0, 0, -0.03]}  # the bottom seam 3 cm below the fist's centre
  # The hold: eleven pinned seam vertices (150 deg of the armhole) and pads around them
  env.garment.grasp_half_width: {values: [5]}
  env.garment.grasp_pad_stiffness: {values: [0, 100, 300, 1000]}
