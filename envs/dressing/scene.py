"""The rigid world in SAPIEN: the participant's arm (static) and the gripper (kinematic).

The cloth solver never imports SAPIEN. This module builds one physics-only SAPIEN scene per env
(`PhysxCpuSystem`, no render device needed) and exports what the solver needs as plain tensors:
the arm's collision capsules, read back from the scene's collision shapes, and the gripper pose.
Swapping the body model or the gripper is a change here, not in the solver.
"""

from __future__ import annotations

import math

import numpy as np
import sapien
import torch
from sapien import physx

from hmpc.envs.dressing.anthropometry import Anthropometry

GRIPPER_HALF_SIZE = (0.01, 0.03, 0.02)  # a PR2-like pinch gripper, for rendering and clearance


def _pose_from_segment(a: torch.Tensor, b: torch.Tensor) -> sapien.Pose:
    """Pose whose local +X runs from a to b (SAPIEN capsules lie along local X)."""
    mid = (0.5 * (a + b)).tolist()
    d = (b - a) / max(float((b - a).norm()), 1e-12)
    # Rotation taking +X to d: axis x cross d, angle acos(x . d).
    axis = torch.linalg.cross(torch.tensor([1.0, 0.0, 0.0], dtype=d.dtype), d)
    s, c = float(axis.norm()), float(d[0])
    if s < 1e-9:
        q = [1.0, 0.0, 0.0, 0.0] if c > 0 else [0.0, 0.0, 0.0, 1.0]
    else:
        half = 0.5 * math.atan2(s, c)
        u = (axis / s).tolist()
        q = [math.cos(half)] + [math.sin(half) * ui for ui in u]
    return sapien.Pose(mid, q)


class DressingScene:
    """One SAPIEN scene: arm actor built from an `Anthropometry`, and a kinematic gripper.

    Example:
        >>> scene = DressingScene(Anthropometry())
        >>> a, b, r = scene.colliders()
        >>> a.shape, r.shape
        (torch.Size([6, 3]), torch.Size([6]))
        >>> scene.set_gripper_pose(torch.tensor([-0.2, 0.0, 0.15]), 0.0)
    """

    def __init__(self, arm: Anthropometry):
        self.scene = sapien.Scene([physx.PhysxCpuSystem()])
        self.scene.set_timestep(0.01)
        self.arm_actor: sapien.Entity | None = None
        self.parts: list[str] = []
        self.build_arm(arm)
        builder = self.scene.create_actor_builder()
        builder.add_box_collision(half_size=GRIPPER_HALF_SIZE)
        self.gripper = builder.build_kinematic(name="gripper")

    def build_arm(self, arm: Anthropometry) -> None:
        """(Re)builds the arm actor for a new participant."""
        if self.arm_actor is not None:
            self.scene.remove_entity(self.arm_actor)
        builder = self.scene.create_actor_builder()
        self.parts = []
        for _name, part, a, b, radius in arm.capsules():
            length = float((b - a).norm())
            if length < 1e-9:
                builder.add_sphere_collision(sapien.Pose(a.tolist()), radius=radius)
            else:
                builder.add_capsule_collision(
                    _pose_from_segment(a, b), radius=radius, half_length=0.5 * length
                )
            self.parts.append(part)
        self.arm_actor = builder.build_static(name="arm")
        self.arm = arm

    def colliders(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Capsule ends a, b (C, 3) and radii (C,) read from the scene's collision shapes."""
        body = self.arm_actor.find_component_by_type(physx.PhysxRigidStaticComponent)
        world = self.arm_actor.pose
        a_list, b_list, r_list = [], [], []
        for shape in body.collision_shapes:
            pose = world * shape.local_pose
            if isinstance(shape, physx.PhysxCollisionShapeCapsule):
                axis = pose.to_transformation_matrix()[:3, 0] * shape.half_length
                a_list.append(pose.p - axis)
                b_list.append(pose.p + axis)
            elif isinstance(shape, physx.PhysxCollisionShapeSphere):
                a_list.append(pose.p)
                b_list.append(pose.p)
            else:
                raise TypeError(
                    f"arm collision shape {type(shape).__name__} is not supported "
                    "by the cloth solver (spheres and capsules only)"
                )
            r_list.append(shape.radius)
        as_t = lambda v: torch.as_tensor(np.asarray(v), dtype=torch.float64)  # noqa: E731
        return as_t(a_list), as_t(b_list), as_t(r_list)

    def set_gripper_pose(self, position: torch.Tensor, yaw: float) -> None:
        q = [math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)]
        self.gripper.set_pose(sapien.Pose(position.tolist(), q))

    def gripper_pose(self) -> tuple[torch.Tensor, float]:
        pose = self.gripper.pose
        w, _, _, z = pose.q
        return torch.as_tensor(pose.p, dtype=torch.float64), 2.0 * math.atan2(z, w)
