# A wandb sweep (https://docs.wandb.ai/models/sweeps/define-sweep-configuration): the learned
# MPC's success over the paper's horizons and both scenarios, one wandb run per grid point.
#   hmpc sweep recipes/sweep_horizons.yaml            # hmpc expands the grid (offline runs)
#   hmpc sweep recipes/sweep_horizons.yaml --agent    # wandb.sweep + wandb.agent (a server)
# Parameters other than horizon_steps and scenario set keys of the base recipe (`recipe`).
name: table1-horizons          # the runs' wandb group
description: Table I cells (10 participants x 8 trials) per horizon and scenario
project: hmpc
method: grid
metric: {name: success_rate, goal: maximize}
parameters:
  horizon_steps: {values: [1, 5, 20]}   # 0.01, 0.05, 0.2 s
  scenario: {values: [full_arm, catch]}
  recipe: {value: recipes/table1.yaml}  # hmpc's base recipe of every run
  trials: {value: 8}
  rows.oracle: {value: []}              # [20]... : the oracle at the run's horizon too
  rows.cem: {value: []}
  rows.mppi: {value: []}
  rows.straight_line: {value: false}
  row_sets: {value: null}               # the hmpc rows only (not table1.yaml's paper set)
  render: {value: null}                 # no 3D pictures per run (hmpc render draws them)
  out_dir: {value: outputs/sweep_horizons}   # runs' Table I outputs; wandb/ holds the runs
