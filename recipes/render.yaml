# Pictures of one trial (`hmpc render`): PNG key frames and an animated GIF, matplotlib only.
# The command's flags (--scenario, --controller, --horizon, --participant, --out) set the keys
# of the same names; --set KEY=VALUE any other.
mpc: recipes/mpc.yaml          # cost, candidates, planner, safety monitor, straight line
checkpoints:                   # F and G for the learned controllers (mpc, cem, mppi)
  estimator: checkpoints/estimator.pt
  predictor: checkpoints/predictor.pt
participants: recipes/participants.yaml   # --participant N: the N-th of its evaluation list
scenario: full_arm             # full_arm | catch
controller: straight_line      # straight_line | mpc | cem | mppi | oracle (hmpc/mpc/controllers.py)
horizon_steps: 20              # env steps (0.2 s) of a planner (not the straight line)
participant: null              # null: the default arm
max_steps: 1500                # 15 s
seed: 0
out_dir: outputs/render
keyframes: 4                   # PNGs: this many evenly spaced steps, or a list (-1: the last)
gif: true                      # the whole trial as an animated GIF
every: 5                       # GIF: one frame every 5 env steps (0.05 s), played in real time
dpi: 100                       # PNGs (the GIF uses 0.8x)
env: {}                        # hmpc.envs.DressingConfig overrides
progress: true
