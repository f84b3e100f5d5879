# Model selection by closed loop (`hmpc select`): each (F, G) pair drives the learned MPC on
# every validation participant in both scenarios; ranked by success, then by peak force.
mpc: recipes/mpc.yaml          # cost, candidates, planner, safety monitor
models:                        # name: {estimator, predictor} checkpoints to compare
  shipped: {estimator: checkpoints/estimator.pt, predictor: checkpoints/predictor.pt}
  random_only: {estimator: checkpoints/random_only/estimator.pt, predictor: checkpoints/random_only/predictor.pt}
participants: recipes/participants.yaml
list: validation               # never evaluation (the final table's people)
scenarios: [full_arm, catch]
horizon_steps: 20              # 0.2 s
max_steps: 1500                # 15 s per trial
seed: 0
out_dir: outputs/select
env: {}                        # hmpc.envs.DressingConfig overrides
progress: true
