# Closed-loop data around the controller that dresses: the oracle (the 28 candidates scored on
# clones of the true simulator) drives from the full-arm start, with exploration, and the trials
# are stored in the layout of random collection (`hmpc collect recipes/collect_oracle.yaml`).
# They show the turn of the opening at the elbow and the upper arm, which random and learned-MPC
# trials rarely reach. Aggregate with `dataset: [data/dressing, data/dressing_oracle]`.
# Each decision simulates 28 candidates for 0.2 s: about 30x the cost of a random trial.
# Rerunning the same command resumes; chunk i is seeded with seed + i.
driver: oracle
out_dir: data/dressing_oracle
trials: 64
trials_per_chunk: 8       # trials simulated together; the oracle's shadow holds 28x as many
workers: 2                # processes (one per core)
backend: process          # process: `workers` spawned processes | ray: one Ray task per chunk
ray: {from: recipes/collect.yaml}   # the Ray resources, as for random collection
steps: 600                # 6 s, as the other collections (aggregated data share one length):
                          # from 15 cm before the fist to the turn at the elbow
seed: 300000              # away from the random and MPC collections' seeds
device: cpu
progress: true
held_out_participants: recipes/participants.yaml   # arms never collected (evaluation, validation)
strain_up_to_force: 10.0  # N: summary.json's edge strain covers each trial's steps before this |F| (the 10 N stop)
mpc: recipes/mpc.yaml     # cost, candidates, timing and the 10 N stop the oracle avoids
horizon_steps: 20         # H_p (0.2 s)
epsilon: 0.2              # share of decisions that take a uniformly random candidate
action_noise: 0.01        # m/s std added to every executed action (0.1x of it on yaw)
guard: {from: recipes/collect.yaml}   # the same exploration guard as random collection
env:                      # hmpc.envs.DressingConfig fields
  scenario: full_arm      # the evaluation start (15 cm before the fist), on random arms
  force_limit: 20.0       # N: collection keeps forces past the controller's 10 N stop
  pose_jitter: 0.01
  max_steps: 100000       # trials end after `steps`, not by truncation
