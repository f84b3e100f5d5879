# Decision quality (`hmpc decisions`): each model's choices scored by the oracle on the driver's
# states (hmpc/eval/decisions.py). --model NAME=ESTIMATOR.pt,PREDICTOR.pt (repeat it) replaces
# `models`; --driver, --scenario, --trials, --max-steps, --seed and --out set the keys of the
# same names, --recipe sets `mpc`; --set KEY=VALUE any key.
mpc: recipes/mpc.yaml          # cost, candidates, timing, safety monitor (the oracle's too)
models: null                   # name: {estimator, predictor} checkpoints to score, as in select.yaml
driver: null                   # the model whose controller moves the envs
horizon_steps: null            # env steps of every controller and the oracle; null: mpc's
scenario: full_arm             # full_arm | catch
trials: 8                      # envs, one trial each (one batched env)
max_steps: 1500                # 15 s per trial at most
seed: 0
out: outputs/decisions.json
