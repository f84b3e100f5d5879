# Deep haptic MPC (paper Sec. IV): cost J (eq. 1), the fixed candidate set, the planner,
# Algorithm 1's timing and the safety monitor. Units as in docs/contracts.md.

planner: fixed_set        # fixed_set (the paper) | cem | mppi (torchrl, same model env)
horizon_steps: 20         # H_p in 10 ms env steps: 1, 5, 20 (0.01/0.05/0.2 s); > 20 recursive
replan_every: 20          # tau_p: env steps between decisions (the action is held meanwhile)
checkpoints:              # trained F and G (hmpc.modules checkpoint files); null: pass a model
  estimator: null
  predictor: null

cost:                     # J = w_force (sum_taxels w f)^2 - w_progress H d.v + w_yaw H |d_yaw|
  w_force: 0.5
  w_progress: 20.0
  w_yaw: 0.5
  direction: [1.0, 0.0, 0.0]          # d_bar: forward, along the forearm (the paper's d)
  direction_frame: gripper            # torso: d = d_bar (paper); gripper: d_bar turned by the
                                      # measured yaw, so that after the turn at the elbow
                                      # "forward" runs along the upper arm (hmpc/mpc/cost.py)
  taxels: [fist, forearm, upper_arm]  # body parts J penalises, or {part: weight}

candidates:               # 7 directions x 4 yaw steps = 28 (table in hmpc/mpc/candidates.py)
  speed: 0.1              # m/s along every direction (normalised); all have vx >= 0
  directions:
    forward: [1.0, 0.0, 0.0]
    forward_down: [1.0, 0.0, -1.0]
    forward_up: [1.0, 0.0, 1.0]
    down: [0.0, 0.0, -1.0]
    up: [0.0, 0.0, 1.0]
    around_elbow: [1.0, 1.0, 0.0]
    along_upper_arm: [0.0, 1.0, 0.0]
  yaw_steps: [-0.01, 0.0, 0.01, 0.02]   # rad per 10 ms step; > 0 turns the opening to +Y

clearance:                # keeps the gripper off the arm (hmpc/mpc/clearance.py; not in the paper's
                          # J): reads the env's arm_clearance / arm_normal; null: off
  min_distance: 0.03      # m, gripper to skin at the end of a held action (a collision: < 0.02)
  weight: 1.0e+9          # cost per metre below it (1e6 per mm): above any J and any stop
                          # avoidance cost, so a clear candidate always wins: a 10 N stop is
                          # the safe failure, the gripper on the arm is not

stop_avoidance:           # candidates whose forecast gripper |F| passes safety.max_force during the
                          # hold rank last, as the oracle ranks those whose true rollout stops
                          # (hmpc/mpc/stop_avoidance.py; not in the paper's J); null: off
  weight: 1.0e+4          # cost per N of forecast |F| above the limit: above any J
  margin: 1.0             # N: forecasts cost from safety.max_force - margin (an uncertain G;
                          # chosen on the validation arms, docs/results.md)

cem:                      # torchrl CEMPlanner; one decision = one held action of horizon_steps
  planning_horizon: 1     # decisions per imagined rollout
  optim_steps: 5
  num_candidates: 64
  top_k: 8

mppi:                     # torchrl MPPIPlanner, advantage = return - best return (no value net)
  planning_horizon: 1
  optim_steps: 5
  num_candidates: 64
  top_k: 8
  temperature: 0.1        # 1/temperature: differences in J (here ~10) that weights average over

safety:                   # halts (zero action, latched) on measurements alone
  max_force: 10.0                       # N, |F| at the end effector
  workspace_low: [-0.3, -0.6, -0.4]     # m, torso frame: the gripper must stay inside
  workspace_high: [0.9, 0.9, 0.6]

straight_line:            # baseline controller: one constant action
  action: [0.1, 0.0, 0.0, 0.0]
