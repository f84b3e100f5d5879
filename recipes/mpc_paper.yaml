# The paper's controller exactly (Sec. IV, eq. 1): recipes/mpc.yaml less what hmpc adds. The
# progress direction d is fixed along +X in the torso frame (not turned by the gripper's yaw),
# and there is no clearance constraint and no stop avoidance; candidates, weights, timing and the
# 10 N monitor are mpc.yaml's.
planner: fixed_set
horizon_steps: 20
replan_every: 20
checkpoints: {from: recipes/mpc.yaml}

cost:
  w_force: 0.5
  w_progress: 20.0
  w_yaw: 0.5
  direction: [1.0, 0.0, 0.0]
  direction_frame: torso
  taxels: [fist, forearm, upper_arm]

candidates: {from: recipes/mpc.yaml}
clearance: null
stop_avoidance: null
cem: {from: recipes/mpc.yaml}
mppi: {from: recipes/mpc.yaml}
safety: {from: recipes/mpc.yaml}
straight_line: {from: recipes/mpc.yaml}
