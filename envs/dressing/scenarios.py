"""Reset modes and success tests: the paper's two evaluation scenarios and self-supervised data.

- ``random``: a random start near the arm, in front of the fist, for self-supervised data
  collection (the collection policy draws a new random action every 0.2 s).
- ``full_arm``: the gripper holds the top of the opening 10 cm above the top of the fist and 15 cm
  in front of it. Success: no safety stop and the seam (the opening's rim) has passed the elbow.
- ``catch``: same distance, but the height is set per arm so that the sleeve's bottom seam meets
  the middle of the fist if the gripper moves straight along +X. Success: the gripper reached the
  elbow's X without exceeding the force limit, with the arm in the sleeve; reaching it ends the
  trial.
"""

from __future__ import annotations

import torch

from hmpc.envs.dressing.anthropometry import Anthropometry

SCENARIOS = ("random", "full_arm", "catch")
START_GAP = 0.15  # m between the fist's front and the opening
FULL_ARM_CLEARANCE = 0.10  # m between the fist's top and the gripper
# (low, high) offset of the random start from the fist's front: above the arm (the opening hangs
# ~0.18 m below the gripper), so that starts range from passing under the fist to missing over it.
# Starts whose hanging sleeve would touch the arm are redrawn (DressingEnv._reset).
RANDOM_BOX = ((-0.25, -0.06, 0.06), (-0.05, 0.06, 0.22))


def check_scenario(name: str) -> str:
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; expected one of {SCENARIOS}")
    return name


def start_position(
    name: str, arm: Anthropometry, rim_drop: float, generator: torch.Generator
) -> torch.Tensor:
    """Gripper start (3,) float64. ``rim_drop``: how far the settled rim hangs below the gripper."""
    fist = torch.tensor(arm.fist_center, dtype=torch.float64)
    front = fist - torch.tensor([arm.fist_radius, 0.0, 0.0], dtype=torch.float64)
    if name == "full_arm":
        return front + torch.tensor(
            [-START_GAP, 0.0, arm.fist_radius + arm.fist_half_height + FULL_ARM_CLEARANCE],
            dtype=torch.float64,
        )
    if name == "catch":
        return front + torch.tensor([-START_GAP, 0.0, rim_drop], dtype=torch.float64)
    low, high = (torch.tensor(b, dtype=torch.float64) for b in RANDOM_BOX)
    u = torch.rand(3, generator=generator, dtype=torch.float64)
    return front + low + (high - low) * u


def seam_passed_elbow(
    progress: torch.Tensor,
    inside: torch.Tensor,
    elbow_arc: torch.Tensor,
    elbow_radius: torch.Tensor,
) -> torch.Tensor:
    """The seam's piercing point lies beyond the elbow by more than the elbow's radius."""
    return inside & (progress > elbow_arc + elbow_radius)
