# Simulated recordings with a hidden garment, for the recovery proof of system identification:
# `hmpc sysid-record recipes/sysid_record.yaml` writes out_dir/<set>/ (recorded-trials layout,
# docs/sysid.md) and out_dir/<set>/record.json (the hidden garment). Then `hmpc sysid`.
out_dir: data/sysid
seed: 0
device: cpu
# F/T sensor noise, on the written recording only (the fit never sees it; docs/sysid.md):
ft_noise:
  force: 0.05             # N: std of white noise per axis and 100 Hz sample (ATI-class)
  torque: 0.003           # N m: the same for torque
  drift:                  # per trial and axis, a bias ramping from 0 at the tare to a uniform
    force: 0.1            # draw in +-this [N] at the trial's end
    torque: 0.0           # [N m]
env:                      # the "robot": hmpc.envs.DressingConfig fields
  scenario: catch         # the env's own starts are not used (each trial names its start)
  velocity_noise: 0.0008  # m/s: the PR2's compliance (uniform +-0.8 mm/s per component and
                          # step, the env's model), which moves the gripper off its commands
  force_limit: 1000.0     # nothing stops a recording early
  garment:                # hidden: friction 0.6, stretch x0.5, damping x2, areal density x1.3
    friction: 0.6
    stretch_stiffness: 10000.0
    damping: 2.0
    areal_density: 0.156
candidates: {from: recipes/mpc.yaml}     # direction names for the segments below
# A trial: a start (a scenario's start or [x, y, z]), an optional offset [m] added to it, and
# segments [action, seconds], an action a candidate direction (at candidates.speed, no yaw) or
# [vx, vy, vz, d_yaw]. Every trial of a set lasts as long (3 s; the short ones end holding
# still in contact). Contact excites the parameters: caught at the fist (stretch), drawn up and
# over it (friction), draped over the forearm and dragged along it (friction, areal density).
# The approach runs at 0.2 m/s so that a short trial reaches the arm; a closer start would hang
# the sleeve on the arm (it diverges). The last two fit trials and the last held-out one pull
# the caught seam on and hold it, loading the fabric to the 5-10 N the controller meets before
# its stop: at 1-1.5 N (the first three) the F/T did not pin stretch down (docs/sysid.md).
sets:
  fit:
    - {start: catch, segments: [[[0.2, 0.0, 0.0, 0.0], 1.0], [[0.15, 0.0, 0.0, 0.0], 0.6], [[0.0, 0.0, 0.0, 0.0], 1.4]]}
    - {start: catch, segments: [[[0.2, 0.0, 0.0, 0.0], 1.0], [forward_up, 0.6], [[0.0, 0.0, 0.0, 0.0], 1.4]]}
    - {start: full_arm, segments: [[[0.2, 0.0, 0.0, 0.0], 0.8], [[0.15, 0.0, -0.05, 0.0], 0.8], [[0.0, 0.0, 0.0, 0.0], 1.4]]}
    - {start: catch, segments: [[[0.2, 0.0, 0.0, 0.0], 1.0], [[0.1, 0.0, 0.0, 0.0], 1.4], [[0.05, 0.0, 0.0, 0.0], 0.2], [[0.0, 0.0, 0.0, 0.0], 0.4]]}
    - {start: catch, offset: [0.0, 0.0, -0.01], segments: [[[0.2, 0.0, 0.0, 0.0], 1.0], [[0.1, 0.0, 0.0, 0.0], 1.4], [[0.05, 0.0, 0.0, 0.0], 0.2], [[0.0, 0.0, 0.0, 0.0], 0.4]]}
  heldout:
    - {start: catch, segments: [[[0.2, 0.0, 0.0, 0.0], 0.8], [[0.12, 0.0, 0.03, 0.0], 0.8], [[0.0, 0.0, 0.0, 0.0], 1.4]]}
    - {start: full_arm, segments: [[[0.2, 0.0, 0.0, 0.0], 0.8], [[0.15, 0.0, -0.08, 0.0], 0.8], [[0.0, 0.0, 0.0, 0.0], 1.4]]}
    - {start: catch, segments: [[[0.2, 0.0, 0.0, 0.0], 1.0], [[0.1, 0.0, 0.0, 0.0], 1.4], [[0.0, 0.0, 0.0, 0.0], 0.6]]}
