"""A guard for exploration: keeps random (or noisy) collection trials clear of the arm and under
the collection force limit, so that trials are not wasted, while they still load the arm.

Random actions held for 0.2 s drive the gripper into the arm or snag the stiff sleeve past the
collection's 20 N limit, and such a trial is thrown away whole. :class:`ExplorationGuard` runs
after the exploring policy, every 10 ms step, and reads ground truth the env writes next to the
measurement (``arm_clearance``, ``arm_normal``; data collection may look, a controller never
does):

- **force**: while the tared |F| exceeds ``max_force``, the gripper follows the garment's pull
  (``retreat_speed`` along F, no yaw), which slackens the cloth;
- **arm**: within ``min_clearance`` of the arm's surface, the velocity component toward the arm
  is replaced by ``retreat_speed`` away from it; with ``min_held_clearance`` set, the same for
  the fabric pinned in the grasp (``held_clearance``, ``held_normal``), which moves with the
  gripper and can reach 10 cm from it (a wide hold's 21 cm arc): its entering the arm ends a
  trial as a gripper collision;
- **workspace**: within ``margin`` of the box, the outward components are removed.

The corrected action is also written as the policy's held action (``("next", held_action)``),
so it lasts until the policy's next decision instead of flickering back.

Example:
    >>> from tensordict import TensorDict
    >>> guard = ExplorationGuard(max_force=12.0, min_clearance=0.04, retreat_speed=0.1,
    ...     workspace_low=(-1, -1, -1), workspace_high=(1, 1, 1), margin=0.05)
    >>> meas = torch.zeros(1, 13); meas[0, 7] = -15.0  # the cloth pulls the gripper back
    >>> td = TensorDict({"measurement": meas, "action": torch.tensor([[0.1, 0.0, 0.0, 0.01]]),
    ...     "arm_clearance": torch.ones(1, 1), "arm_normal": torch.tensor([[0.0, 0.0, 1.0]]),
    ...     ("next", "held_action"): torch.zeros(1, 4)}, batch_size=[1])
    >>> guard(td)["action"].tolist()
    [[-0.10000000149011612, 0.0, 0.0, 0.0]]
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from hmpc import keys

GUARDED = "guarded"  # (1,) bool, per step: the guard changed the action


class ExplorationGuard(TensorDictModuleBase):
    """Corrects an exploring policy's ``action`` (module doc); apply it after the policy."""

    def __init__(
        self,
        max_force: float,
        min_clearance: float,
        retreat_speed: float,
        workspace_low: Sequence[float],
        workspace_high: Sequence[float],
        margin: float,
        min_held_clearance: float | None = None,
    ) -> None:
        super().__init__()
        if not (max_force > 0 and min_clearance > 0 and retreat_speed > 0 and margin >= 0):
            raise ValueError(
                "ExplorationGuard: max_force, min_clearance and retreat_speed must be > 0, "
                f"margin >= 0; got {max_force}, {min_clearance}, {retreat_speed}, {margin}"
            )
        if min_held_clearance is not None and not min_held_clearance > 0:
            raise ValueError(
                "ExplorationGuard: min_held_clearance must be > 0 or None, got "
                f"{min_held_clearance}"
            )
        self.max_force, self.retreat_speed, self.margin = max_force, retreat_speed, margin
        self.register_buffer("low", torch.tensor(workspace_low, dtype=torch.float32))
        self.register_buffer("high", torch.tensor(workspace_high, dtype=torch.float32))
        # (clearance key, normal key, limit): the gripper's, then the held fabric's if guarded
        self._clearances = [(keys.ARM_CLEARANCE, keys.ARM_NORMAL, min_clearance)]
        if min_held_clearance is not None:
            self._clearances.append((keys.HELD_CLEARANCE, keys.HELD_NORMAL, min_held_clearance))
        self.in_keys = [keys.MEASUREMENT, keys.ACTION]
        self.in_keys += [
            k for clearance, normal, _ in self._clearances for k in (clearance, normal)
        ]
        self.out_keys = [keys.ACTION, GUARDED, ("next", keys.HELD_ACTION)]

    @classmethod
    def from_config(cls, cfg: dict) -> ExplorationGuard:
        """From a recipe's ``guard`` section (its keys are this class's arguments)."""
        return cls(**cfg)

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        x = tensordict.get(keys.MEASUREMENT)
        action = tensordict.get(keys.ACTION).clone()
        v = action[:, :3]
        force = x[:, keys.FORCE]
        magnitude = torch.linalg.vector_norm(force, dim=-1, keepdim=True)

        # Workspace: no outward motion near a face of the box.
        pos = x[:, keys.POS]
        out_low = (pos < self.low + self.margin) & (v < 0)
        out_high = (pos > self.high - self.margin) & (v > 0)
        near_box = out_low | out_high
        v = torch.where(near_box, torch.zeros_like(v), v)

        # Arm: replace the inward component by a retreat along the surface normal (of the
        # gripper, then of the held fabric, which the gripper's motion carries along).
        near_arm = torch.zeros_like(magnitude, dtype=torch.bool)
        for clearance_key, normal_key, limit in self._clearances:
            normal = tensordict.get(normal_key)
            inward = (v * normal).sum(-1, keepdim=True)
            near = (tensordict.get(clearance_key) < limit) & (inward < self.retreat_speed)
            v = torch.where(near, v - inward * normal + self.retreat_speed * normal, v)
            near_arm |= near

        # Force: follow the garment's pull until it slackens.
        snagged = magnitude > self.max_force
        pull = force / magnitude.clamp_min(1e-9)
        v = torch.where(snagged, self.retreat_speed * pull, v)
        action[:, :3] = v
        action[:, 3:] = torch.where(snagged, torch.zeros_like(action[:, 3:]), action[:, 3:])

        changed = near_box.any(-1, keepdim=True) | near_arm | snagged
        held = tensordict.get(("next", keys.HELD_ACTION))
        tensordict.set(keys.ACTION, action)
        tensordict.set(GUARDED, changed)
        tensordict.set(("next", keys.HELD_ACTION), torch.where(changed, action, held))
        return tensordict


__all__ = ["GUARDED", "ExplorationGuard"]
