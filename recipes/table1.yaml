# Table I of the paper in simulation: `hmpc table1 recipes/table1.yaml` (resumable: a rerun
# skips the chunks already in out_dir/chunks/). The paper: 10 participants x 2 scenarios x
# 3 horizons x 8 trials = 480 trials of the learned MPC.
mpc: recipes/mpc.yaml          # the `hmpc` rows' controller: cost, candidates, planners, safety
checkpoints:                   # F and G (the shipped pair)
  estimator: checkpoints/estimator.pt
  predictor: checkpoints/predictor.pt
participants:
  file: recipes/participants.yaml
  list: evaluation             # the 10 arms never used for training or tuning
  count: null                  # null: all of them; n: the first n
scenarios: [full_arm, catch]
trials: 8                      # per participant, scenario and row
pose_jitter: 0.01              # m: each trial moves the fist by a uniform draw in +-0.01 per
                               # axis; the robot's start stays set for the listed arm
rows:                          # the table's controllers; [] or false leaves one out
  mpc: [1, 5, 20]              # learned MPC, the paper's planner, horizons in 10 ms env steps
  oracle: [1, 5, 20]           # the same cost and candidates scored on the true simulator
  cem: [20]                    # torchrl's CEM on the same model env (mpc.yaml's cem section)
  mppi: [20]                   # torchrl's MPPI (mpc.yaml's mppi section)
  straight_line: true          # the paper's baseline, 0.1 m/s along +X
row_sets:                      # more sets of rows beside `rows`, each with its own MPC recipe;
                               # their row names carry the set's name; null: the hmpc rows only
  paper:                       # the paper's controller exactly: d along +X in the torso frame,
    mpc: recipes/mpc_paper.yaml  # no clearance, no stop avoidance (table1.md lists what each adds)
    rows: {mpc: [1, 5, 20], oracle: [1, 5, 20]}
max_steps: 1500                # 15 s per trial at most
batch_size: 48                 # envs simulated together: the (row, trial) grid is cut into
                               # chunks of at most this many, each saved when done
workers: 2                     # processes (one per core), each simulating one chunk at a time
backend: process               # process: `workers` spawned processes | ray: one Ray task per chunk
ray:                           # read on backend: ray (pip install -e '.[ray]'; README, "On a cluster")
  address: null                # null: a local Ray of workers x num_cpus_per_worker CPUs; auto, HOST:PORT: a cluster
  num_cpus_per_worker: 1       # CPUs Ray reserves for each chunk's task
  threads_per_worker: 1        # torch threads in each task; 1: the process backend's numbers
                               # (no GPUs: Table I's chunks run on the CPU)
seed: 0
out_dir: outputs/table1
progress: true
env: {}                        # hmpc.envs.DressingConfig overrides (not scenario / jitter)
render:                        # after the table: one trial per scenario in 3D (PNG + GIF in
  recipe: recipes/render.yaml  # out_dir/render/, `hmpc render`); null: no pictures
  controller: mpc              # a controller kind, as in recipes/render.yaml
  horizon_steps: 20
  participant: 0               # index into the evaluation list
