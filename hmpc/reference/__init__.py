"""Cross-checks of our cloth simulator against an established engine (MuJoCo's flex).

Optional: ``pip install -e '.[reference]'``; the modules import MuJoCo only when a model is
built, so hmpc runs without it. `mujoco_cloth` builds our gown, grasp and arm in MuJoCo;
`compare` replays the same gripper paths in both engines (docs/simulator.md, "Cross-check
against MuJoCo").
"""
