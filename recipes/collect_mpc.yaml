# Closed-loop data (DAgger-style): the learned MPC drives, with exploration, and the trials are
# stored in the same layout as random collection (`hmpc collect recipes/collect_mpc.yaml`).
# Train on both with `dataset: [data/dressing, data/dressing_mpc]` in a training recipe.
# Rerunning the same command resumes; chunk i is seeded with seed + i.
driver: mpc
out_dir: data/dressing_mpc
trials: 400
trials_per_chunk: 16      # trials simulated together (one batched env) and written as one chunk
workers: 2                # processes (one per core)
backend: process          # process: `workers` spawned processes | ray: one Ray task per chunk
ray: {from: recipes/collect.yaml}   # the Ray resources, as for random collection
steps: 600                # 6 s per trial at 100 Hz; one decision every 20 steps
record_from: 0            # steps driven before the stored `steps` begin (e.g. 900: past the elbow)
seed: 100000              # away from the random collection's seeds
device: cpu
progress: true
held_out_participants: recipes/participants.yaml   # arms never collected (evaluation, validation)
strain_up_to_force: 10.0  # N: summary.json's edge strain covers each trial's steps before this |F| (the 10 N stop)
mpc: recipes/mpc.yaml     # cost, candidates, planner (fixed_set), timing
checkpoints:              # the controller that drives: the models of the previous round
  estimator: checkpoints/estimator.pt
  predictor: checkpoints/predictor.pt
horizon_steps: 20         # H_p (0.2 s)
epsilon: 0.2              # share of decisions that take a uniformly random candidate
action_noise: 0.01        # m/s std added to every executed action (0.1x of it on yaw, rad/step)
guard: {from: recipes/collect.yaml}   # the same exploration guard as random collection
env:                      # hmpc.envs.DressingConfig fields
  scenario: random        # random starts in front of the fist; full_arm | catch: those starts
  force_limit: 20.0       # N: collection keeps forces past the controller's 10 N stop
  pose_jitter: 0.01
  max_steps: 100000       # trials end after `steps`, not by truncation
