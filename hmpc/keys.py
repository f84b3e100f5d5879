"""TensorDict keys and measurement layout shared by env, models, planner and controller.

Every component imports its keys from here so that the contract is written once.
"""

from __future__ import annotations

# --- the env <-> model <-> planner contract -----------------------------------------------
MEASUREMENT = "measurement"  # (13,) float32 at 100 Hz, torso frame, tared F/T
FORCE_MAP = "force_map"  # (37,) float32, newtons per taxel
ACTION = "action"  # (4,) float32: vx, vy, vz [m/s], d_yaw [rad per 10 ms step]

# --- measurement layout x_t = (position 3, velocity 3, yaw 1, force 3, torque 3) ------------
MEAS_DIM = 13
POS = slice(0, 3)
VEL = slice(3, 6)
YAW = slice(6, 7)
FORCE = slice(7, 10)
TORQUE = slice(10, 13)
CHANNEL_GROUPS = {"position": POS, "velocity": VEL, "yaw": YAW, "force": FORCE, "torque": TORQUE}

N_TAXELS = 37
ACTION_DIM = 4

# --- timing -------------------------------------------------------------------------------
CONTROL_DT = 0.01  # s, one env step = one measurement (100 Hz)
STEPS_PER_DECISION = 20  # 5 Hz replanning: one action is held for 20 env steps

# --- diagnostics the env writes next to the measurement (ground truth, never model input) ----
UNTARED_WRENCH = "untared_wrench"  # (6,) force and torque before the per-trial tare
PART_FORCE = "part_force"  # (3,) total contact force magnitude on fist, forearm, upper arm
PROGRESS = "progress"  # (1,) arc length [m] the opening has travelled along the arm
SEAM_POSITION = "seam_position"  # (3,) centroid of the opening's rim (the seam)
ARM_IN_SLEEVE = "arm_in_sleeve"  # (1,) bool: the arm passes through the opening
SIM_ERROR = "sim_error"  # (1,) bool: the cloth diverged; the trial is not data
SAFETY_STOP = "safety_stop"  # (1,) bool: |F| at the gripper exceeded the limit
SUCCESS = "success"  # (1,) bool: the scenario's success test holds
ARM_CLEARANCE = "arm_clearance"  # (1,) m from the gripper's origin to the arm's surface
ARM_NORMAL = "arm_normal"  # (3,) unit vector from the arm's nearest point to the gripper
HELD_CLEARANCE = "held_clearance"  # (1,) m from the fabric pinned in the grasp to the arm
HELD_NORMAL = "held_normal"  # (3,) unit vector from the arm to that fabric's nearest vertex
REACHED_ELBOW_X = "reached_elbow_x"  # (1,) bool: the gripper's X is at or past the elbow's
OUT_OF_REACH = "out_of_reach"  # (1,) bool: the gripper left the workspace box
GRIPPER_COLLISION = "gripper_collision"  # (1,) bool: the gripper or its held seam hit the arm
COMPLETE = "dressing_complete"  # (1,) bool: the arm in the sleeve up to the shoulder

# --- learned-model state (hmpc.modules): recurrent states carried in the tensordict ---------
# Each is (num_layers, hidden) per batch element. torchrl's LSTMModule reads them at the root
# and writes the advanced state under ("next", key).
ESTIMATOR_H = "estimator_h"
ESTIMATOR_C = "estimator_c"
PREDICTOR_H = "predictor_h"
PREDICTOR_C = "predictor_c"
IS_INIT = "is_init"  # (1,) bool: this step starts a trial (torchrl's InitTracker key)
PREDICTED_MEASUREMENTS = "predicted_measurements"  # (20, 13): predictor G's output x_{t+1..t+20}

# --- action bounds (docs/contracts.md) -------------------------------------------------------
MAX_SPEED = 0.25  # m/s, bound on each of vx, vy, vz
MAX_YAW_STEP = 0.02  # rad per 10 ms env step, bound on |d_yaw|
ACTION_LOW = (-MAX_SPEED, -MAX_SPEED, -MAX_SPEED, -MAX_YAW_STEP)  # the env's action spec
ACTION_HIGH = (MAX_SPEED, MAX_SPEED, MAX_SPEED, MAX_YAW_STEP)

# --- taxel groups of the force map (indices into FORCE_MAP, fist -> shoulder) ---------------
TAXELS_FIST = slice(0, 9)
TAXELS_FOREARM = slice(9, 25)
TAXELS_UPPER_ARM = slice(25, 37)
TAXEL_GROUPS = {"fist": TAXELS_FIST, "forearm": TAXELS_FOREARM, "upper_arm": TAXELS_UPPER_ARM}

# --- planner and controller ------------------------------------------------------------------
MODEL_STATE = "model_state"  # nested TensorDict: recurrent states of F and G (HapticModel)
CANDIDATE_INDEX = "candidate_index"  # () int64: the fixed-set candidate chosen at a decision
CANDIDATE_COST = "candidate_cost"  # (N,) float32: cost J of every candidate at a decision

# --- policy state (hmpc.mpc.policy): carried in the tensordict like a recurrent state; a policy
# reads it at the root and writes the advanced state under ("next", key) ---------------------
HELD_ACTION = "held_action"  # (4,) float32: the action chosen at the latest decision
POLICY_STEP = "policy_step"  # (1,) int64: env steps since the trial began (decision clock)
STOPPED = "stopped"  # (1,) bool: the safety monitor halted this env (latched)
STOP_CAUSE = "stop_cause"  # (1,) int64: hmpc.mpc.policy.StopCause of the first trip
DECIDED = "decided"  # (1,) bool, written per step: the policy made a decision at this step
ESTIMATED_FORCE_MAP = "estimated_force_map"  # (37,) float32: F's force map for this step
SCRIPT_SEGMENT = "script_segment"  # (1,) int64: hmpc.mpc.scripted.ScriptedDresser's segment + 1
SCRIPT_STEP = "script_step"  # (1,) int64: its steps into that segment

# --- training datasets (hmpc.train): per-trial entries next to the (N, T, ...) sequences ---
VALID = "valid"  # (N,) bool: the trial is usable as training data
PARTICIPANT = "participant"  # (N,) int64: body/participant id, for splits by participant
ANTHROPOMETRY = "anthropometry"  # (N, 8) float32: the arm's lengths, ANTHROPOMETRY_RANGES order
# Closed-loop collection (driver mpc) also stores CANDIDATE_INDEX (N, T), the executed candidate.
PLANNED_INDEX = "planned_index"  # (N, T) int64: the controller's own choice there (argmin J)
