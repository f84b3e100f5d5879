"""The hospital-gown sleeve: a tapered cloth tube as a structured grid, and its constraints.

Vertex ``(ring i, around j)`` has index ``i * n_around + j``. Ring 0 is the entry opening: its rim
is the seam where the sleeve is sewn onto the gown body (the paper's "inner seam"). Around index
``j = 0`` is the top of the rim, where the gripper pinches the garment.

Rest geometry is given in the gripper's frame with the rim's top at the origin, the opening facing
+X (its normal along the forearm) and the sleeve running toward -X, away from the person.

Because the mesh is a structured grid, every constraint family splits into colours whose
constraints share no vertex, so a colour can be projected in one vectorised pass (graph-coloured
Gauss-Seidel) without write conflicts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class GarmentConfig:
    """Sleeve geometry and material. Lengths in metres, compliance in m/N (XPBD)."""

    opening_radius: float = 0.11  # armhole: ~0.69 m circumference
    cuff_radius: float = 0.075
    length: float = 0.38
    n_around: int = 24  # multiple of 4 (bending colours)
    n_rings: int = 19
    areal_density: float = 0.12  # kg/m^2 (120 g/m^2 woven cotton-poly)
    stretch_compliance: float = 0.0  # woven fabric: as stiff as the solver allows
    shear_compliance: float = 0.05  # woven fabric shears easily (trellising)
    bend_compliance: float = 0.3  # folds and bunches at low force
    hem_bend_compliance: float = 1e-4  # the stitched hem at the opening keeps the rim round
    friction: float = 0.4  # Coulomb coefficient against skin (0.4-0.65)
    # The gripper pinches the rim's top arc (this many rim vertices each side of the top one)
    # and the fabric just behind it: holding an arc, not a point, fixes the opening's orientation
    # so that it faces the fist instead of tipping back under the sleeve's weight.
    grasp_half_width: int = 2

    def __post_init__(self) -> None:
        if self.n_around % 4 != 0 or self.n_around < 8:
            raise ValueError(
                f"GarmentConfig.n_around must be a multiple of 4 >= 8, got {self.n_around}"
            )
        if self.n_rings < 4:
            raise ValueError(f"GarmentConfig.n_rings must be >= 4, got {self.n_rings}")
        for name in ("opening_radius", "cuff_radius", "length", "areal_density"):
            if not getattr(self, name) > 0:
                raise ValueError(f"GarmentConfig.{name} must be positive")
        if not 0.0 <= self.friction <= 2.0:
            raise ValueError(f"GarmentConfig.friction must lie in [0, 2], got {self.friction}")


@dataclass
class ConstraintColor:
    """One colour of distance constraints: no two share a vertex."""

    a: torch.Tensor  # (n,) long
    b: torch.Tensor  # (n,) long
    rest: torch.Tensor  # (n,) float
    compliance: torch.Tensor  # (n,) float, m/N
    family: str


@dataclass
class SleeveMesh:
    rest_positions: torch.Tensor  # (V, 3) gripper frame
    mass: torch.Tensor  # (V,) kg, lumped
    triangles: torch.Tensor  # (F, 3) long, for rendering and plots
    colors: list[ConstraintColor]
    stretch_edges: torch.Tensor  # (E, 2) long: ring + axial edges, for strain checks
    stretch_rest: torch.Tensor  # (E,)
    rim: torch.Tensor  # (n_around,) long, ring 0 in order around the opening
    grasp: torch.Tensor  # (G,) long, the pinched patch
    n_around: int
    n_rings: int

    @property
    def n_vertices(self) -> int:
        return self.rest_positions.shape[0]

    @property
    def total_mass(self) -> float:
        return float(self.mass.sum())


def build_sleeve(cfg: GarmentConfig) -> SleeveMesh:
    """Builds the sleeve mesh and its coloured constraints (float64 on CPU)."""
    na, nr = cfg.n_around, cfg.n_rings
    i = torch.arange(nr, dtype=torch.float64)[:, None]
    j = torch.arange(na, dtype=torch.float64)[None, :]
    s = i / (nr - 1)
    radius = cfg.opening_radius + (cfg.cuff_radius - cfg.opening_radius) * s
    # j = 0 at the top; the opening's centre sits one radius below the gripper.
    theta = 2 * math.pi * j / na
    x = -cfg.length * s.expand(nr, na)
    y = radius * torch.sin(theta)
    z = -cfg.opening_radius + radius * torch.cos(theta)
    pos = torch.stack([x, y.expand(nr, na), z], dim=-1).reshape(-1, 3)

    def vid(ii: torch.Tensor, jj: torch.Tensor) -> torch.Tensor:
        return ii * na + jj % na

    ii, jj = torch.meshgrid(torch.arange(nr), torch.arange(na), indexing="ij")
    colors: list[ConstraintColor] = []

    def add(family: str, a: torch.Tensor, b: torch.Tensor, compliance, mask_sets) -> None:
        for mask in mask_sets:
            aa, bb = a[mask], b[mask]
            if aa.numel() == 0:
                continue
            rest = (pos[aa] - pos[bb]).norm(dim=-1)
            comp = compliance(aa) if callable(compliance) else torch.full_like(rest, compliance)
            colors.append(ConstraintColor(aa, bb, rest, comp, family))

    flat_i, flat_j = ii.reshape(-1), jj.reshape(-1)
    # Stretch around each ring and along the sleeve; two colours each by parity.
    add(
        "ring",
        vid(flat_i, flat_j),
        vid(flat_i, flat_j + 1),
        cfg.stretch_compliance,
        [flat_j % 2 == 0, flat_j % 2 == 1],
    )
    ax = flat_i < nr - 1
    add(
        "axial",
        vid(flat_i[ax], flat_j[ax]),
        vid(flat_i[ax] + 1, flat_j[ax]),
        cfg.stretch_compliance,
        [flat_i[ax] % 2 == 0, flat_i[ax] % 2 == 1],
    )
    # Shear: both diagonals of each quad.
    si, sj = flat_i[ax], flat_j[ax]
    add("shear", vid(si, sj), vid(si + 1, sj + 1), cfg.shear_compliance, [si % 2 == 0, si % 2 == 1])
    add("shear", vid(si, sj + 1), vid(si + 1, sj), cfg.shear_compliance, [si % 2 == 0, si % 2 == 1])

    # Bending as skip-one distances; the opening's ring is the stiffer hem.
    def ring_bend_compliance(a: torch.Tensor) -> torch.Tensor:
        on_rim = a < na
        return torch.where(on_rim, cfg.hem_bend_compliance, cfg.bend_compliance).double()

    add(
        "bend",
        vid(flat_i, flat_j),
        vid(flat_i, flat_j + 2),
        ring_bend_compliance,
        [(flat_j // 2) % 2 == 0, (flat_j // 2) % 2 == 1],
    )
    bx = flat_i < nr - 2
    bi, bj = flat_i[bx], flat_j[bx]
    add(
        "bend",
        vid(bi, bj),
        vid(bi + 2, bj),
        cfg.bend_compliance,
        [(bi // 2) % 2 == 0, (bi // 2) % 2 == 1],
    )

    # Lumped mass: each quad's area split among its four corners.
    q00 = vid(si, sj)
    q01, q10, q11 = vid(si, sj + 1), vid(si + 1, sj), vid(si + 1, sj + 1)
    area = 0.5 * (
        torch.cross(pos[q01] - pos[q00], pos[q10] - pos[q00], dim=-1).norm(dim=-1)
        + torch.cross(pos[q10] - pos[q11], pos[q01] - pos[q11], dim=-1).norm(dim=-1)
    )
    mass = torch.zeros(nr * na, dtype=torch.float64)
    for q in (q00, q01, q10, q11):
        mass.index_add_(0, q, cfg.areal_density * area / 4)
    triangles = torch.cat([torch.stack([q00, q10, q01], -1), torch.stack([q01, q10, q11], -1)])

    stretch = [c for c in colors if c.family in ("ring", "axial")]
    edges = torch.cat([torch.stack([c.a, c.b], -1) for c in stretch])
    rim = vid(torch.zeros(na, dtype=torch.long), torch.arange(na))
    rim_arc = torch.arange(-cfg.grasp_half_width, cfg.grasp_half_width + 1)
    behind = torch.arange(-cfg.grasp_half_width + 1, cfg.grasp_half_width)
    grasp = torch.cat(
        [vid(torch.zeros_like(rim_arc), rim_arc), vid(torch.ones_like(behind), behind)]
    )
    return SleeveMesh(
        rest_positions=pos,
        mass=mass,
        triangles=triangles,
        colors=colors,
        stretch_edges=edges,
        stretch_rest=torch.cat([c.rest for c in stretch]),
        rim=rim,
        grasp=grasp,
        n_around=na,
        n_rings=nr,
    )
