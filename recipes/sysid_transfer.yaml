# Does system identification pay off? (issue 30; docs/sysid.md, "Transfer, closed loop")
# `hmpc sysid-transfer recipes/sysid_transfer.yaml`: record the "robot" (a hidden garment), fit
# the simulator to it, collect fine-tuning data in the fitted and in the hidden simulator,
# fine-tune the shipped pair on each, and dress the validation arms in the hidden garment with
# (a) the shipped pair, (b) the pair tuned in the fitted simulator, (c) the one tuned in the
# hidden simulator (the ceiling). Rerunning resumes; every stage writes under out_dir.
out_dir: outputs/sysid_transfer
hidden:                   # the robot's garment (GarmentConfig fields; the others keep defaults)
  friction: 0.9           # default 0.65 (at 0.45 the shipped pair dressed 10/10 at 0.05 s:
                          # nothing to recover; docs/sysid.md)
  areal_density: 0.18     # kg/m^2, 1.5x the default
  stretch_stiffness: 10000.0   # N/m, 0.5x the default
shipped: {estimator: checkpoints/estimator.pt, predictor: checkpoints/predictor.pt}
record:                   # excitation trials with the robot's noise; env.garment := hidden
  recipe: recipes/sysid_record.yaml
  set: {}
fit:                      # CMA-ES over the garment; trials, heldout and out_dir set here
  recipe: recipes/sysid.yaml
  set: {generations: 16, landscape_points: 0}
collect:                  # the fine-tuning data, the same in both simulators but the garment
  random:
    recipe: recipes/collect.yaml
    set: {trials: 400, seed: 5000000}
  mpc_full_arm:           # the shipped pair driving, stored from 6 s in (past the elbow)
    recipe: recipes/collect_mpc.yaml
    set: {trials: 96, env.scenario: full_arm, record_from: 600, seed: 5100000}
  mpc_full_arm_900:       # and from 9 s in (up the upper arm)
    recipe: recipes/collect_mpc.yaml
    set: {trials: 64, env.scenario: full_arm, record_from: 900, seed: 5200000}
  mpc_catch:              # the catch start, from its first step
    recipe: recipes/collect_mpc.yaml
    set: {trials: 64, env.scenario: catch, record_from: 0, seed: 5300000}
train:                    # init_from, dataset and out_dir set here; the rest as the shipped
  estimator:              # pair was fine-tuned (the recipes stored in checkpoints/*.pt)
    recipe: recipes/train_estimator.yaml
    set: {optim.lr: 5.0e-4, train.max_epochs: 25, train.patience: 8}
  predictor:              # G's dropout and its high-side force loss (kappa), which the
    recipe: recipes/train_predictor.yaml   # controller's stop avoidance relies on
    set: {optim.lr: 5.0e-4, train.max_epochs: 200, train.patience: 20, model.dropout: 0.1,
          loss.force_underforecast_weight: 1.0}
evaluate:                 # hmpc select in the hidden garment; validation arms only
  recipe: recipes/select.yaml
  set: {scenarios: [full_arm, catch]}
horizon_steps: [20, 5]    # 0.2 s (the issue's) and 0.05 s, where the shipped pair is weaker
seeds: [0, 1, 2]          # one closed-loop trial per arm, scenario, horizon and seed
workers: 2                # trainings and seeds run at once (one core each)
target_points: 5          # (b) within this many points of (c)
progress: true
