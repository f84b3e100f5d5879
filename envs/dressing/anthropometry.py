"""Participants: arm anthropometry, its capsule model and the 37-taxel layout.

Frame (the robot's torso frame, translated so that the nominal fist centre is the origin):
+X runs along the forearm from the fist to the elbow, +Y along the upper arm from the elbow to the
shoulder, +Z is up. The posture is the paper's: right arm, elbow bent 90 degrees, forearm and
upper arm horizontal, fist closed.

The arm is a chain of spheres and capsules (a sphere is a capsule whose two ends coincide)::

    fist (upright capsule) - wrist capsule - forearm capsule - elbow (sphere) - upper arm capsule
    - shoulder (sphere)

The fist is an upright capsule (axis along Z, ``fist_half_height`` each side of its centre), not
a sphere: a closed fist's knuckles make a flat front over its whole height, and a hem that meets
it is held there. On a sphere friction holds a hem only within atan(mu) of the equator (+-27 deg
for mu = 0.5, a +-2 cm band), so a stiff sleeve's seam slid over or under it instead of catching.

Taxels (37) sit on that surface and are derived from the anthropometry:

    ======  =======  ==========================================================
    index   part     placement
    ======  =======  ==========================================================
    0-8     fist     front (-X), and 8 points at 45 deg steps around the X axis,
                     45 deg back from the front
    9-24    forearm  4 rings at 20, 40, 60, 80 % of fist->elbow, 4 per ring
                     (top, +Y, bottom, -Y)
    25-36   upper    3 rings at 25, 50, 75 % of elbow->shoulder, 4 per ring
            arm      (top, +X, bottom, -X)
    ======  =======  ==========================================================
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch

# Sampling ranges [low, high] in metres, after the lab's earlier simulator (see the env issue).
ANTHROPOMETRY_RANGES: dict[str, tuple[float, float]] = {
    "fist_radius": (0.042, 0.050),
    "wrist_radius": (0.033, 0.037),
    "forearm_radius": (0.040, 0.045),
    "elbow_radius": (0.048, 0.052),
    "upper_arm_radius": (0.050, 0.058),
    "shoulder_radius": (0.065, 0.085),
    "forearm_length": (0.28, 0.34),
    "upper_arm_length": (0.30, 0.34),
}


# Capsules per finger when it wraps round the fist (Anthropometry.finger_wrap > 0): 45 deg
# each at a wrap of pi, a chord 3.5 mm inside the arc on a 4.6 cm fist.
FINGER_SEGMENTS = 4


@dataclass(frozen=True)
class Anthropometry:
    """One participant's arm, in metres. ``fist_center`` is the fist's centre in the torso frame."""

    fist_radius: float = 0.046
    wrist_radius: float = 0.035
    forearm_radius: float = 0.042
    elbow_radius: float = 0.05
    upper_arm_radius: float = 0.054
    shoulder_radius: float = 0.075
    forearm_length: float = 0.31  # fist centre -> elbow centre
    upper_arm_length: float = 0.32  # elbow centre -> shoulder centre
    fist_center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # Half the straight part of the fist's upright capsule: a fist 2 * (fist_radius + 0.015),
    # ~12 cm, from the little finger to the thumb. Not sampled (not in ANTHROPOMETRY_RANGES).
    fist_half_height: float = 0.015
    # The curled fingers across the fist's front (thumb up, palm in: they lie one above the
    # other), each a capsule along Y of radius finger_radius flush with the fist's front, with a
    # groove between neighbours in which a seam can lodge; 0: the bare upright capsule. Not
    # sampled.
    fingers: int = 0
    finger_radius: float = 0.011
    # Radians of the fist's circumference each finger wraps, centred on its front: a knuckle row
    # that curls round the fist as a real one does, its centreline on the fist's surface (so
    # the grooves between fingers are finger_radius deep all along, and do not run out at the
    # fist's sides), in FINGER_SEGMENTS capsules (on the radius of the fist's straight part:
    # a finger above it, on the cap, stands 1-2 mm prouder). 0: straight capsules along Y,
    # 0.6 fist_radius each side, flush with the front.
    finger_wrap: float = 0.0
    # Height of the finger stack's centre above the fist's centre: fingers lifted towards the
    # fist's top leave its lower front smooth (a ridge a seam pulled up and forward lodges
    # under, and one pulled down slides off). 0: the stack centred on the fist.
    finger_lift: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.fist_half_height) and self.fist_half_height >= 0):
            raise ValueError(
                f"Anthropometry.fist_half_height must be >= 0, got {self.fist_half_height}"
            )
        if not (0 <= self.fingers <= 4 and 0 < self.finger_radius < self.fist_radius):
            raise ValueError(
                "Anthropometry: fingers must lie in [0, 4] and finger_radius in (0, fist_radius)"
            )
        half_stack = self.fingers * self.finger_radius + abs(self.finger_lift)
        top = self.fist_radius + self.fist_half_height
        if not math.isfinite(self.finger_lift) or half_stack > top:
            raise ValueError(
                "Anthropometry: the fingers (finger_lift included) reach beyond the fist's height"
            )
        if not (0 <= self.finger_wrap <= 1.5 * math.pi):
            raise ValueError(
                f"Anthropometry.finger_wrap must lie in [0, 1.5 pi] rad, got {self.finger_wrap}"
            )
        for name in ANTHROPOMETRY_RANGES:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"Anthropometry.{name} must be a positive length, got {value}")
        if self.forearm_length < 2 * self.fist_radius + self.elbow_radius:
            raise ValueError("Anthropometry.forearm_length is too short for the fist and elbow")

    @classmethod
    def sample(cls, generator: torch.Generator, pose_jitter: float = 0.0) -> Anthropometry:
        """Draws a participant uniformly from ``ANTHROPOMETRY_RANGES``; jitters the fist."""
        u = torch.rand(len(ANTHROPOMETRY_RANGES) + 3, generator=generator, dtype=torch.float64)
        values = {
            name: lo + (hi - lo) * float(u[i])
            for i, (name, (lo, hi)) in enumerate(ANTHROPOMETRY_RANGES.items())
        }
        jitter = tuple(pose_jitter * (2 * float(x) - 1) for x in u[-3:])
        return cls(**values, fist_center=jitter)

    def as_dict(self) -> dict[str, float | tuple[float, float, float]]:
        return dataclasses.asdict(self)

    # --- derived geometry -----------------------------------------------------------------
    def joints(self) -> dict[str, torch.Tensor]:
        """Key points of the arm's centreline (float64, torso frame)."""
        f = torch.tensor(self.fist_center, dtype=torch.float64)
        ex = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
        ey = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
        elbow = f + self.forearm_length * ex
        return {
            "fist": f,
            "mid_forearm": f + 0.5 * self.forearm_length * ex,
            "elbow": elbow,
            "shoulder": elbow + self.upper_arm_length * ey,
        }

    def capsules(self) -> list[tuple[str, str, torch.Tensor, torch.Tensor, float]]:
        """(name, part, end a, end b, radius) of every collider, fist first."""
        j = self.joints()
        up = torch.tensor([0.0, 0.0, self.fist_half_height], dtype=torch.float64)
        return [
            ("fist", "fist", j["fist"] - up, j["fist"] + up, self.fist_radius),
            *self._finger_capsules(),
            ("wrist", "forearm", j["fist"], j["mid_forearm"], self.wrist_radius),
            ("forearm", "forearm", j["mid_forearm"], j["elbow"], self.forearm_radius),
            ("elbow", "forearm", j["elbow"], j["elbow"], self.elbow_radius),
            ("upper_arm", "upper_arm", j["elbow"], j["shoulder"], self.upper_arm_radius),
            ("shoulder", "upper_arm", j["shoulder"], j["shoulder"], self.shoulder_radius),
        ]

    @property
    def n_capsules(self) -> int:
        """``len(self.capsules())``, without building them: fixed per env."""
        return 6 + self.fingers * (FINGER_SEGMENTS if self.finger_wrap else 1)

    def _finger_capsules(self) -> list[tuple[str, str, torch.Tensor, torch.Tensor, float]]:
        rho, R = self.finger_radius, self.fist_radius
        fist = self.joints()["fist"]
        fingers = []
        for i in range(self.fingers):  # from the index finger (top) down
            z = (0.5 * (self.fingers - 1) - i) * 2 * rho + self.finger_lift
            if self.finger_wrap == 0:
                c = fist + torch.tensor([rho - R, 0.0, z], dtype=torch.float64)
                half_width = torch.tensor([0.0, 0.6 * R, 0.0], dtype=torch.float64)
                fingers.append((f"finger_{i}", "fist", c - half_width, c + half_width, rho))
                continue
            # A polyline on the fist's surface, angle 0 at its front (-X).
            t = torch.linspace(-0.5, 0.5, FINGER_SEGMENTS + 1, dtype=torch.float64)
            t = t * self.finger_wrap
            ring = [-R * torch.cos(t), R * torch.sin(t), torch.full_like(t, z)]
            ends = fist + torch.stack(ring, dim=1)
            for k in range(FINGER_SEGMENTS):
                fingers.append((f"finger_{i}_{k}", "fist", ends[k], ends[k + 1], rho))
        return fingers

    def centerline(self) -> torch.Tensor:
        """Polyline (3, 3) from the fist's front tip through the elbow to the shoulder."""
        j = self.joints()
        tip = j["fist"] - torch.tensor([self.fist_radius, 0.0, 0.0], dtype=torch.float64)
        return torch.stack([tip, j["elbow"], j["shoulder"]])

    def elbow_arc_length(self) -> float:
        """Arc length along ``centerline`` from the fist tip to the elbow centre."""
        return self.fist_radius + self.forearm_length

    def shoulder_arc_length(self) -> float:
        return self.elbow_arc_length() + self.upper_arm_length

    def taxels(self) -> torch.Tensor:
        """(37, 3) taxel positions on the arm's surface (float64), layout in the module doc."""
        j = self.joints()
        pts: list[torch.Tensor] = []
        # Fist: the front point and a ring 45 deg back from it.
        r = self.fist_radius
        pts.append(j["fist"] + torch.tensor([-r, 0.0, 0.0], dtype=torch.float64))
        for k in range(8):
            phi = 2 * math.pi * k / 8
            d = torch.tensor(
                [
                    -math.cos(math.pi / 4),
                    math.sin(math.pi / 4) * math.cos(phi),
                    math.sin(math.pi / 4) * math.sin(phi),
                ],
                dtype=torch.float64,
            )
            pts.append(j["fist"] + r * d)
        # Forearm rings: top, +Y, bottom, -Y.
        around_x = [(0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (0.0, 0.0, -1.0), (0.0, -1.0, 0.0)]
        for frac in (0.2, 0.4, 0.6, 0.8):
            c = j["fist"] + torch.tensor(
                [frac * self.forearm_length, 0.0, 0.0], dtype=torch.float64
            )
            radius = self.wrist_radius if frac <= 0.5 else self.forearm_radius
            pts += [c + radius * torch.tensor(d, dtype=torch.float64) for d in around_x]
        # Upper-arm rings: top, +X, bottom, -X.
        around_y = [(0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (-1.0, 0.0, 0.0)]
        for frac in (0.25, 0.5, 0.75):
            c = j["elbow"] + torch.tensor(
                [0.0, frac * self.upper_arm_length, 0.0], dtype=torch.float64
            )
            pts += [
                c + self.upper_arm_radius * torch.tensor(d, dtype=torch.float64) for d in around_y
            ]
        return torch.stack(pts)
