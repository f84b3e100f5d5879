# Sixteen fit trials (the three of recipes/sysid_record.yaml and thirteen more starts,
# directions and yaw turns) and the same held-out pair, with the same noise: the robot's
# velocity noise (0.8 mm/s), which moves the gripper off its commands (a fit's `replay: path`
# follows the recorded motion; `replay: command` does not, and a fit on few trials then
# over-fits the noise), and the F/T sensor noise (docs/sysid.md, "noisy recordings").
# `hmpc sysid-record recipes/sysid_record_noisy.yaml`, then `hmpc sysid
# recipes/sysid.yaml --set trials=data/sysid_noisy16/fit --set heldout=data/sysid_noisy16/heldout ...`.
out_dir: data/sysid_noisy16
seed: 0
device: cpu
ft_noise:                 # as recipes/sysid_record.yaml: N, N m, on the recording only
  force: 0.05
  torque: 0.003
  drift: {force: 0.1, torque: 0.0}
env:
  scenario: catch
  velocity_noise: 0.0008  # the robot's compliance, as in collection and evaluation
  force_limit: 1000.0
  garment:                # hidden: friction 0.6, stretch x0.5, damping x2, areal density x1.3
    friction: 0.6
    stretch_stiffness: 10000.0
    damping: 2.0
    areal_density: 0.156
candidates: {from: recipes/mpc.yaml}
sets:
  fit:
    - {start: catch, segments: [[[0.2, 0.0, 0.0, 0.0], 1.0], [[0.15, 0.0, 0.0, 0.0], 0.6]]}
    - {start: catch, segments: [[[0.2, 0.0, 0.0, 0.0], 1.0], [forward_up, 0.6]]}
    - {start: full_arm, segments: [[[0.2, 0.0, 0.0, 0.0], 0.8], [[0.1, 0.0, -0.1, 0.0], 0.8]]}
    - {start: catch, offset: [0.0, 0.01, 0.0], segments: [[[0.2, 0.0, 0.0, 0.0], 0.8], [[0.15, 0.03, 0.0, 0.0], 0.8]]}
    - {start: catch, offset: [0.0, -0.01, 0.01], segments: [[[0.2, 0.0, 0.0, 0.0], 0.8], [[0.12, -0.03, 0.05, 0.0], 0.8]]}
    - {start: full_arm, offset: [0.0, 0.01, 0.0], segments: [[[0.2, 0.0, 0.0, 0.0], 0.8], [[0.15, 0.0, -0.05, 0.0], 0.8]]}
    - {start: full_arm, offset: [0.0, -0.01, 0.0], segments: [[[0.2, 0.0, 0.0, 0.0], 0.8], [[0.12, 0.0, 0.0, 0.0], 0.8]]}
    - {start: catch, segments: [[[0.2, 0.0, 0.0, 0.0], 0.8], [[0.1, 0.0, 0.08, 0.0], 0.8]]}
    - {start: full_arm, offset: [0.0, 0.0, 0.01], segments: [[[0.2, 0.0, 0.0, 0.0], 0.8], [[0.15, 0.0, 0.0, 0.005], 0.8]]}
    - {start: catch, offset: [0.0, 0.01, 0.01], segments: [[[0.2, 0.0, 0.0, 0.0], 0.8], [[0.15, 0.0, 0.03, -0.005], 0.8]]}
    - {start: catch, offset: [0.0, 0.0, 0.01], segments: [[[0.15, 0.0, 0.0, 0.0], 1.0], [[0.15, 0.02, 0.0, 0.0], 0.6]]}
    - {start: full_arm, offset: [0.0, -0.01, 0.01], segments: [[[0.2, 0.0, 0.0, 0.0], 0.8], [[0.12, -0.02, -0.04, 0.0], 0.8]]}
    - {start: catch, offset: [0.0, -0.01, 0.0], segments: [[[0.2, 0.0, 0.0, 0.0], 0.8], [[0.1, 0.0, 0.0, 0.01], 0.8]]}
    - {start: full_arm, segments: [[[0.2, 0.0, 0.0, 0.0], 0.8], [[0.2, 0.0, -0.03, -0.005], 0.8]]}
    - {start: catch, offset: [0.0, 0.02, 0.0], segments: [[[0.2, 0.0, 0.0, 0.0], 0.8], [[0.12, -0.02, 0.06, 0.0], 0.8]]}
    - {start: full_arm, offset: [0.0, 0.0, -0.01], segments: [[[0.2, 0.0, 0.0, 0.0], 0.8], [[0.15, 0.02, 0.02, 0.0], 0.8]]}
  heldout:
    - {start: catch, segments: [[[0.2, 0.0, 0.0, 0.0], 0.8], [[0.12, 0.0, 0.03, 0.0], 0.8]]}
    - {start: full_arm, segments: [[[0.2, 0.0, 0.0, 0.0], 0.8], [[0.15, 0.0, -0.08, 0.0], 0.8]]}
