# The horizon effect (`hmpc horizon-spread`, hmpc/eval/horizon_spread.py; docs/horizon_effect.md):
# in states of closed-loop trials of the shipped learned MPC, every candidate's forecast (F o G,
# the MPC's planner) and true (the oracle's simulator clones) force after each horizon.
mpc: recipes/mpc.yaml          # cost, candidates, planner, clearance, stop avoidance
checkpoints:                   # F and G: the shipped pair
  estimator: checkpoints/estimator.pt
  predictor: checkpoints/predictor.pt
participants: recipes/participants.yaml
list: validation               # never evaluation (Table I's arms)
count: 4                       # the first n arms of the list; null: all
horizons: [1, 5, 20]           # env steps: 0.01 / 0.05 / 0.2 s
regions:                       # name: one trial per arm of the learned MPC at driver_horizon_steps
                               # on the scenario; states at its first decision with the gripper's X
                               # past the joint's X + each offset [m], and with |F| at the gripper
                               # at each of forces [N] once past the first offset
  fist:                        # the catch: the seam hooks the fist (0.3 -> 1.7 N along these X)
    {scenario: catch, joint: fist, driver_horizon_steps: 20, offsets: [0.04, 0.1, 0.16], forces: [4.0]}
  elbow:                       # the turn at the elbow (1 -> 3.5 N along these X)
    {scenario: full_arm, joint: elbow, driver_horizon_steps: 20, offsets: [0.0, 0.04, 0.08], forces: [5.0]}
  elbow_0.01s:                 # the 0.01 s MPC's own turn (Table I's 0.01 s cell), up to the stop
    {scenario: full_arm, joint: elbow, driver_horizon_steps: 1, offsets: [0.08], forces: [5.0, 8.0, 9.0]}
  elbow_0.05s:                 # the 0.05 s MPC's (Table I's 0.05 s cell)
    {scenario: full_arm, joint: elbow, driver_horizon_steps: 5, offsets: [0.08], forces: [5.0, 8.0, 9.0]}
max_steps: 1000                # per trial: the thresholds are passed by then (or never)
seed: 0
env: {}                        # hmpc.envs.DressingConfig overrides (not scenario)
out_dir: outputs/horizon_spread
