# Self-supervised data collection (paper Sec. III): `hmpc collect recipes/collect.yaml`.
# Rerunning the same command resumes; chunk i is seeded with seed + i.
driver: random            # random actions (this recipe) | mpc (recipes/collect_mpc.yaml)
out_dir: data/dressing
trials: 4000              # the paper used 10,800: 92 min on 2 cores (README, "On a cluster")
trials_per_chunk: 25      # trials simulated together (one batched env) and written as one chunk
workers: 2                # processes (one per core)
backend: process          # process: `workers` spawned processes | ray: one Ray task per chunk
ray:                      # read on backend: ray (pip install -e '.[ray]'; README, "On a cluster")
  address: null           # null: a local Ray of workers x num_cpus_per_worker CPUs; auto, HOST:PORT: a cluster
  num_cpus_per_worker: 1  # CPUs Ray reserves for each chunk's task
  threads_per_worker: 1   # torch threads in each task (the C cloth step is one); 1: the process backend's numbers
  num_gpus_per_worker: 0  # GPUs reserved per task (a fraction shares one); the chunk runs on `device`
steps: 600                # 6 s per trial at 100 Hz; a new random action every 20 steps
seed: 0
device: cpu
progress: true
held_out_participants: recipes/participants.yaml   # arms never collected (evaluation, validation)
strain_up_to_force: 10.0  # N: summary.json's edge strain covers each trial's steps before this |F| (the 10 N stop)
candidate_fraction: 0.5   # share of draws taken from the planner's 28 candidates (perturbed)
perturbation: 0.02        # m/s std added to a candidate draw (0.1x of it on yaw)
uniform_low: [0.0, -0.12, -0.12, -0.02]   # the other draws: uniform in this box
uniform_high: [0.18, 0.12, 0.12, 0.02]
candidates: {from: recipes/mpc.yaml}   # the planner's 28, defined once in the MPC recipe
guard:                    # hmpc.data.guard.ExplorationGuard (null: unguarded random actions)
  max_force: 12.0         # N: above it the gripper follows the garment's pull (limit: 20 N)
  min_clearance: 0.045    # m from the arm's surface (the gripper collides at 0.02 m)
  min_held_clearance: null  # m: the fabric pinned in the grasp kept this far off too (null: the
                          # gripper only, as the shipped data; 0.04 for a wide hold, docs/catch_design.md)
  retreat_speed: 0.1      # m/s, away from the snag or the arm
  margin: 0.05            # m inside the env's workspace box: no outward motion
env:                      # hmpc.envs.DressingConfig fields
  scenario: random        # random starts in front of the fist; full_arm | catch: those starts
  force_limit: 20.0       # N: collection keeps forces past the controller's 10 N stop
  pose_jitter: 0.01
  max_steps: 100000       # trials end after `steps`, not by truncation
