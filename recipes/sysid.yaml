# System identification with CMA-ES (paper Sec. V): fit the simulator's garment so that the
# simulated F/T of recorded trials, replayed open loop, matches the recording.
# `hmpc sysid recipes/sysid.yaml`; rerunning resumes (a larger `generations` extends a run).
out_dir: outputs/sysid
trials: data/sysid/fit        # recorded trials (docs/sysid.md): hmpc sysid-record / sysid-convert
heldout: data/sysid/heldout   # scored before and after the fit, never fitted (null: none)
generations: 16               # the recovery run of docs/sysid.md, "A synthetic-likelihood fit"
population: 8                 # candidates per generation; one batch of population x
                              # loss_copies x trials envs
sigma0: 0.2                   # initial CMA-ES step in the unit cube of the parameters
seed: 1                       # pycma's (>= 1)
device: cpu
progress: true
weights: {force: 1.0, torque: 100.0}   # per channel, on the MSE in N^2 and (N m)^2
loss: synthetic_likelihood    # of the recording under loss_copies replays per candidate (itself
                              # and copies nudged by 1e-6): where loaded contact is chaotic a
                              # squared error prefers a garment that slips less over the truth;
                              # mse: the weighted squared F/T error of one replay (docs/sysid.md)
loss_copies: 6                # replays per candidate of the synthetic likelihood
loss_window_s: 0.1            # the loss compares means over windows this long (0.01: every step)
heldout_window_s: 0.5         # the held-out measure (fit.json's *_window_rmse, recovery's
                              # window_rmse_ratio): RMSE of F/T means over windows this long
chaos_ensemble: 16            # the defaults, fit and truth also scored as this many copies
                              # moved by +-1e-6: where contact is chaotic the exact truth replays
                              # its own recording bit for bit and no other simulator can; the
                              # copies' mean error is the floor (recovery's *_to_chaos_floor)
replay: path                  # the gripper follows the recorded positions and yaw (what the robot
                              # did); command: the recorded actions (exact without velocity noise)
# GarmentConfig material fields (envs/dressing/garment.py MATERIAL_FIELDS): bounds, scale
# (linear | log) and mode (absolute: the field's value | factor: times env.garment's).
parameters:
  friction: {low: 0.2, high: 1.2, scale: linear, mode: absolute}
  stretch_stiffness: {low: 0.2, high: 5.0, scale: log, mode: factor}
  damping: {low: 0.25, high: 8.0, scale: log, mode: factor}
  areal_density: {low: 0.5, high: 2.0, scale: log, mode: factor}
landscape_points: 8           # with simulated recordings: loss along each parameter at the truth
profile:                      # identifiability: the loss along each parameter through the optimum
  points: 5                   # values across its bounds, on its scale (0: no profiles)
  move: 0.1                   # the optimum moved by +-10 %: F/T pins a parameter down when
  rise: 0.25                  # both moves raise the loss by > 25 % of its magnitude (with mse,
                              # and above the chaos band) and no farther value scores below
                              # that; recovery within `move` is required of those only
env:                          # the replay's DressingConfig; its garment is the starting point
  scenario: catch             # only its done flags; every trial starts where it was recorded
  velocity_noise: 0.0         # open loop: the recorded actions exactly
  force_limit: 1000.0
wandb: {mode: offline, project: hmpc-sysid}   # the run lands in out_dir/wandb
