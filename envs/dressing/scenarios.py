"""Scenarios: where a trial starts and when it succeeds or ends, as objects registered by name.

A scenario is a :class:`Scenario` subclass with a start pose (``start_position``, ManiSkill's
``_initialize_episode``) and its success and failure tests (``evaluate``, ManiSkill's
``evaluate``). ``DressingConfig(scenario=name)`` looks it up in the registry; add one with
:func:`register_scenario`, without editing the env:

    >>> class Hover(Scenario):
    ...     '''The opening 20 cm in front of the fist; nothing ends the trial but a failure.'''
    ...     def start_position(self, arm, rim_drop, generator):
    ...         return fist_front(arm) + torch.tensor([-0.2, 0.0, 0.0], dtype=torch.float64)
    >>> _ = register_scenario("hover", Hover())
    >>> get_scenario("hover").start_position(Anthropometry(), 0.18, None).shape
    torch.Size([3])

The three built-in scenarios are the paper's two evaluation scenarios and self-supervised data:

- ``random``: a random start near the arm, in front of the fist, for self-supervised data
  collection (the collection policy draws a new random action every 0.2 s).
- ``full_arm``: the gripper holds the top of the opening 15 cm in front of the fist, at the height
  per arm at which the sleeve's bottom seam passes 1.5 cm under the fist if the gripper moves
  straight along +X (the top of the opening is then 4-6 cm above the fist). Success: no safety
  stop and the seam (the opening's rim) has passed the elbow.
- ``catch``: same distance, but the height is set per arm so that the sleeve's bottom seam meets
  the middle of the fist if the gripper moves straight along +X. Success: the gripper reached the
  elbow's X without exceeding the force limit, with the arm in the sleeve; reaching it ends the
  trial.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from hmpc.envs.dressing.anthropometry import Anthropometry

START_GAP = 0.15  # m between the fist's front and the opening
# m between the fist's bottom and the bottom seam at the full_arm start. The paper holds its
# gown's opening 10 cm above the fist's top; ours hangs 0.19 m, so that rule put the bottom seam
# 2-3 cm below the fist's centre and a straight pull caught the fist in 12 of 40 validation
# trials (+-1 cm fist jitter): a catch scenario inside the full-arm one
# (docs/log/results-2026-12.md).
FULL_ARM_SEAM_BELOW_FIST = 0.015
# (low, high) offset of the random start from the fist's front: above the arm (the opening hangs
# ~0.18 m below the gripper), so that starts range from passing under the fist to missing over it.
# Starts whose hanging sleeve would touch the arm are redrawn (DressingEnv._draw_start).
RANDOM_BOX = ((-0.25, -0.06, 0.06), (-0.05, 0.06, 0.22))


@dataclass(frozen=True)
class TrialFlags:
    """What the env measured at this step, per env (each ``(B,)`` bool): a scenario's input."""

    safety_stop: torch.Tensor  # |F| at the gripper above the env's force limit
    sim_error: torch.Tensor  # the cloth diverged
    gripper_collision: torch.Tensor  # the gripper itself touched the arm
    out_of_reach: torch.Tensor  # the gripper left the env's workspace box
    arm_in_sleeve: torch.Tensor  # the arm passes through the opening
    seam_passed_elbow: torch.Tensor  # latched since the reset (:func:`seam_passed_elbow`)
    dressing_complete: torch.Tensor  # the opening reached the shoulder, arm in the sleeve
    reached_elbow_x: torch.Tensor  # the gripper's X is at or past the elbow's

    @property
    def failed(self) -> torch.Tensor:
        """Any outcome that ends every scenario's trial."""
        return self.safety_stop | self.sim_error | self.gripper_collision | self.out_of_reach

    @property
    def clean(self) -> torch.Tensor:
        """No safety stop, no divergence, no gripper collision (a success needs this)."""
        return ~(self.safety_stop | self.sim_error | self.gripper_collision)


class Scenario:
    """A start pose and the success and failure tests of a trial.

    Subclasses implement :meth:`start_position` and may override :meth:`evaluate` (default:
    never a success; a failure ends the trial). ``clear_of_arm``: starts whose hanging sleeve
    would touch the arm are redrawn (for random starts).
    """

    clear_of_arm: bool = False

    def start_position(
        self, arm: Anthropometry, rim_drop: float, generator: torch.Generator
    ) -> torch.Tensor:
        """Gripper start (3,) float64 in the torso frame; ``rim_drop``: how far the settled rim
        hangs below the gripper [m]."""
        raise NotImplementedError

    def evaluate(self, flags: TrialFlags) -> tuple[torch.Tensor, torch.Tensor]:
        """``success`` and ``terminated``, each (B,) bool."""
        return torch.zeros_like(flags.safety_stop), flags.failed


def fist_front(arm: Anthropometry) -> torch.Tensor:
    """(3,) float64: the front of the fist, where every built-in start is measured from."""
    fist = torch.tensor(arm.fist_center, dtype=torch.float64)
    return fist - torch.tensor([arm.fist_radius, 0.0, 0.0], dtype=torch.float64)


class RandomStart(Scenario):
    """Random starts in :data:`RANDOM_BOX` in front of the fist, for data collection; no
    success test, a failure ends the trial."""

    clear_of_arm = True

    def start_position(self, arm, rim_drop, generator):
        low, high = (torch.tensor(b, dtype=torch.float64) for b in RANDOM_BOX)
        u = torch.rand(3, generator=generator, dtype=torch.float64)
        return fist_front(arm) + low + (high - low) * u


class FullArm(Scenario):
    """The paper's full-arm scenario: success when the seam has passed the elbow, cleanly; the
    trial ends at a failure or when the opening reaches the shoulder. The start is set per arm,
    as the catch's: the bottom seam clears the fist, so the elbow is where a straight pull is
    caught."""

    def start_position(self, arm, rim_drop, generator):
        fist_bottom = arm.fist_radius + arm.fist_half_height
        return fist_front(arm) + torch.tensor(
            [-START_GAP, 0.0, rim_drop - fist_bottom - FULL_ARM_SEAM_BELOW_FIST],
            dtype=torch.float64,
        )

    def evaluate(self, flags):
        success = flags.seam_passed_elbow & flags.clean
        return success, flags.failed | flags.dressing_complete


class Catch(Scenario):
    """The paper's catch scenario: success when the gripper reaches the elbow's X cleanly with
    the arm in the sleeve; reaching it ends the trial."""

    def start_position(self, arm, rim_drop, generator):
        return fist_front(arm) + torch.tensor([-START_GAP, 0.0, rim_drop], dtype=torch.float64)

    def evaluate(self, flags):
        # The paper's criterion (elbow's X reached under 10 N) plus the arm in the sleeve: a
        # sleeve dragged sideways off the fist also reaches the elbow's X, dressing nothing.
        success = flags.reached_elbow_x & flags.arm_in_sleeve & flags.clean
        return success, flags.failed | flags.reached_elbow_x


_REGISTRY: dict[str, Scenario] = {}


def register_scenario(name: str, scenario: Scenario) -> Scenario:
    """Makes ``scenario`` available as ``DressingConfig(scenario=name)``; returns it."""
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario {name!r} must be a Scenario, got {type(scenario).__name__}")
    _REGISTRY[name] = scenario
    return scenario


def get_scenario(name: str) -> Scenario:
    """The scenario registered as ``name``; ``ValueError`` naming the known ones otherwise."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown scenario {name!r}; expected one of {tuple(_REGISTRY)}")
    return _REGISTRY[name]


def check_scenario(name: str) -> str:
    get_scenario(name)
    return name


register_scenario("random", RandomStart())
register_scenario("full_arm", FullArm())
register_scenario("catch", Catch())


def seam_passed_elbow(
    progress: torch.Tensor,
    inside: torch.Tensor,
    elbow_arc: torch.Tensor,
    elbow_radius: torch.Tensor,
) -> torch.Tensor:
    """The seam's piercing point lies beyond the elbow by more than the elbow's radius."""
    return inside & (progress > elbow_arc + elbow_radius)
