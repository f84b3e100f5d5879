"""Keeping the gripper off the arm: a cost on held actions that would bring it too close.

The paper's J only looks at the garment's forces, so nothing in it keeps a rigid gripper that
a learned model steers toward lower predicted force off the arm, where the garment goes slack
(in ``hmpc table1`` with J alone, 8 of 20 learned-MPC trials at 0.2 s on ``full_arm`` ended
with the gripper on the forearm; docs/log/results-2026-12.md). :class:`ClearanceConstraint`
does, from the env's ``arm_clearance`` (distance from the gripper's origin to the skin) and
``arm_normal`` (the unit outward normal there), i.e. the arm's pose, which the robot knows from
calibration as the paper's start positions do. It knows nothing about the garment.

The clearance after holding a velocity ``v`` for ``t`` seconds is predicted to first order,
``c + t v . n``; outside a convex capsule the distance grows at least that fast, so the
prediction never overestimates it near a single capsule. Below ``min_distance`` the cost is
``weight`` per metre of shortfall, far above any J, so a candidate that stays clear always wins,
and when none does the one that gets least close (or moves away fastest) wins. The recipe's
weight also outranks :mod:`hmpc.mpc.stop_avoidance`: a 10 N stop is the safe failure, the
gripper on the arm is not.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import nn

from hmpc.keys import ACTION_DIM, ARM_CLEARANCE, ARM_NORMAL, CONTROL_DT, STEPS_PER_DECISION


class ClearanceConstraint(nn.Module):
    """Cost (*B, K) of K held actions from gripper clearances (*B, 1) and normals (*B, 3).

    Args:
        min_distance: the clearance [m] a held action must leave at its end (the env counts a
            gripper closer than 0.02 m as a collision).
        weight: cost per metre below ``min_distance``.
        hold_steps: env steps of 10 ms an action is held (the controller's ``replan_every``).

    Example:
        >>> constraint = ClearanceConstraint(min_distance=0.03, weight=1e5, hold_steps=20)
        >>> clearance = torch.tensor([[0.035]])       # 3.5 cm above the forearm
        >>> normal = torch.tensor([[0.0, 0.0, 1.0]])  # the skin's normal points up
        >>> down, forward = [0.0, 0.0, -0.1, 0.0], [0.1, 0.0, 0.0, 0.0]
        >>> constraint(clearance, normal, torch.tensor([[down, forward]])).tolist()
        [[1500.0, 0.0]]
    """

    in_keys = (ARM_CLEARANCE, ARM_NORMAL)  # what it reads, besides the actions

    def __init__(
        self, min_distance: float, weight: float, hold_steps: int = STEPS_PER_DECISION
    ) -> None:
        super().__init__()
        if not 0 < min_distance < float("inf"):
            raise ValueError(f"clearance.min_distance must be > 0 [m], got {min_distance!r}")
        if not 0 < weight < float("inf"):
            raise ValueError(f"clearance.weight must be > 0, got {weight!r}")
        if isinstance(hold_steps, bool) or not isinstance(hold_steps, int) or hold_steps < 1:
            raise ValueError(f"hold_steps must be an int >= 1, got {hold_steps!r}")
        self.min_distance, self.weight = float(min_distance), float(weight)
        self.hold_s = hold_steps * CONTROL_DT

    @classmethod
    def from_config(
        cls, config: Mapping | None, hold_steps: int = STEPS_PER_DECISION
    ) -> ClearanceConstraint | None:
        """From the ``clearance`` section of ``recipes/mpc.yaml``; ``None`` (off) for null."""
        if config is None:
            return None
        allowed = {"min_distance", "weight"}
        if not isinstance(config, Mapping) or set(config) != allowed:
            got = sorted(config) if isinstance(config, Mapping) else config
            raise ValueError(f"the clearance section needs exactly {sorted(allowed)}, got {got}")
        return cls(float(config["min_distance"]), float(config["weight"]), hold_steps)

    def predicted(
        self,
        clearance: torch.Tensor,
        normal: torch.Tensor,
        actions: torch.Tensor,
        steps: int | None = None,
    ) -> torch.Tensor:
        """(*B, K) clearance [m] after holding each action for ``steps`` env steps (default:
        ``hold_steps``), to first order."""
        if actions.shape[-1] != ACTION_DIM:
            raise ValueError(f"actions must end in {ACTION_DIM} entries, got {actions.shape}")
        batch = actions.shape[:-2]
        if clearance.shape != (*batch, 1) or normal.shape != (*batch, 3):
            raise ValueError(
                f"{ARM_CLEARANCE!r} and {ARM_NORMAL!r} must have shapes {(*batch, 1)} and "
                f"{(*batch, 3)}, got {tuple(clearance.shape)} and {tuple(normal.shape)}"
            )
        if not (torch.isfinite(clearance).all() and torch.isfinite(normal).all()):
            raise ValueError(f"{ARM_CLEARANCE!r} or {ARM_NORMAL!r} contains NaN or inf")
        approach = torch.linalg.vecdot(actions[..., :3], normal.unsqueeze(-2))
        hold_s = self.hold_s if steps is None else steps * CONTROL_DT
        return clearance + hold_s * approach

    def forward(
        self, clearance: torch.Tensor, normal: torch.Tensor, actions: torch.Tensor
    ) -> torch.Tensor:
        shortfall = (self.min_distance - self.predicted(clearance, normal, actions)).clamp_min(0)
        return self.weight * shortfall


__all__ = ["ClearanceConstraint"]
