# The main job (`make demo` / `hmpc demo`): a short Table I (hmpc/eval/table1.py, keys as in
# recipes/table1.yaml) on the 10 evaluation participants, the learned MPC at the paper's three
# horizons and the straight line, one trial per cell, within 5 minutes on 2 CPU cores.
mpc: recipes/mpc.yaml
checkpoints:
  estimator: checkpoints/estimator.pt
  predictor: checkpoints/predictor.pt
participants:
  file: recipes/participants.yaml
  list: evaluation
  count: null
scenarios: [full_arm, catch]
trials: 1
pose_jitter: 0.01
rows:
  mpc: [1, 5, 20]
  oracle: []                   # [20] adds the oracle (28 simulator clones per decision: ~8x)
  cem: []
  mppi: []
  straight_line: true
row_sets: null                 # table1.yaml's `paper` set (the paper's J exactly) doubles the time
max_steps: 1500                # 15 s, as in table1.yaml: a shorter limit counts a full_arm trial
                               # past the elbow as dressed before a later 10 N stop could end it
batch_size: 40                 # one chunk per scenario
workers: 2                     # one scenario per core
backend: process               # process | ray (recipes/table1.yaml)
ray: {from: recipes/table1.yaml}
seed: 0
out_dir: outputs/demo
progress: true
env: {}
render: null                   # pictures cost 1-2 min per trial here (make demo: <= 5 min);
                               # `hmpc render` or table1's render section draws them
