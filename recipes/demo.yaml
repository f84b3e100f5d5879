# The main job (`make demo` / `hmpc demo`): the learned controller on the default arm.
mpc: recipes/mpc.yaml          # cost, candidates, planner, safety monitor
checkpoints:                   # the shipped pair (README: how it was trained)
  estimator: checkpoints/estimator.pt
  predictor: checkpoints/predictor.pt
scenarios: [full_arm, catch]
horizons: [1, 5, 20]           # env steps: 0.01, 0.05, 0.2 s
oracle: false                  # true adds the oracle row (28 clones of the true simulator per
                               # decision: ~8x the demo's simulation, past make demo's 5 minutes)
trials: 2                      # per scenario and controller
max_steps: 1500                # 15 s
seed: 0
out_dir: outputs/demo
progress: true
env: {}                        # hmpc.envs.DressingConfig overrides
