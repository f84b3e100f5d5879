"""The hospital gown around the armhole: a tapered sleeve sewn into a strip of gown body.

Geometry (metres, in the gripper's frame with the armhole's top at the origin):

- The **sleeve** is a tapered tube of ``n_rings`` rings of ``n_around`` vertices, from the
  armhole (ring 0, radius ``opening_radius``) to the cuff (``cuff_radius``), ``length`` long,
  running toward -X, away from the person. Vertex ``(ring i, around j)`` has index
  ``i * n_around + j``; ``j = 0`` is the top.
- Ring 0 is the **armhole seam**, where the sleeve is sewn into the gown body (the paper's
  "inner seam"). The stitched seam is stiffer in bending (``hem_bend_stiffness``).
- The **gown strip** is the part of the gown body around the armhole: an annulus ``strip_width``
  wide in the armhole's plane (x = 0), ``strip_rings`` rings of ``n_around`` vertices after the
  sleeve's. A loose tube's opening flattens under its own weight and folds freely when its bottom
  meets the fist; sewn into the gown body it keeps its shape, so a hooked seam carries load at
  once (the opening cannot simply fold away).
- The gripper pinches the top of the armhole: ``2 * grasp_half_width + 1`` seam vertices and the
  fabric just behind (sleeve) and above (gown) them. The default is one seam vertex, a
  fingertip's pinch: the opening hangs from it and faces the fist.
- The **pads** around the pinch (``grasp_pad_stiffness``): a PR2's fingertips clamp a fold of
  fabric between two pads ~2 cm across, and its arm is compliant, so the opening neither pivots
  freely about the pinch nor is held rigidly. Every vertex within ``grasp_pad_reach`` grid steps
  (a row or a column: 2.1 cm along the sleeve to 5.5 cm on the strip's edge) of a pinched one
  is held at its rest place in the gripper by a zero-length spring of that stiffness: a finite
  compliance in position and in orientation, whose pull the gripper feels. One step is the
  fingertips' pads; more is fabric gathered in the hand, a hold that keeps a wide arc of the
  seam in place while it is light and yields when it is loaded. They are the last entries of
  ``SleeveMesh.grasp`` (after the ``n_pinned`` pinned ones).

Material (SI units; woven cotton/poly gown fabric, 120 g/m^2):

- ``stretch_stiffness`` [N/m]: tensile stiffness per unit width (force per width per strain).
  Kawabata-type tensile tests of woven gown fabric give a few per cent strain at ~5 N per cm of
  width, i.e. ~2e4 N/m. An edge of length L carrying the area A (half of each adjacent quad)
  is a spring of ``stretch_stiffness * A / L^2`` N/m.
- ``shear_stiffness`` [N/m]: in-plane shear rigidity (woven fabric trellises easily; KES shear
  rigidity ~1 gf/cm/deg ~ 50 N/m). Each quad's two diagonals are springs of
  ``shear_stiffness * A_quad / L^2``.
- ``bend_stiffness``, ``hem_bend_stiffness`` [N/m]: skip-one "bending" springs (a vertex to the
  next-but-one along a ring or along the sleeve), the seam ring's being the stiff stitched hem.
  These are spring constants, not a flexural rigidity: fabric folds at low force.
- ``areal_density`` [kg/m^2], lumped on the vertices by quad area; ``friction`` the Coulomb
  coefficient against skin (0.4-0.65 measured); ``damping`` [1/s] air drag on every vertex.

The constraint set is a list of springs (``SleeveMesh.springs``) with a family code each, so
that the solver turns a material into per-spring stiffness with one gather (`spring_stiffness`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

# Spring families, in the order of `SPRING_FAMILIES` (the codes in SleeveMesh.family).
SPRING_FAMILIES = ("stretch", "shear", "bend", "hem_bend")
STRETCH, SHEAR, BEND, HEM_BEND = range(4)
# Every spring joins grid vertex (r, j) to (r + dr, j + dj) (columns wrap around): one block of
# springs per (family, dr, dj), for every r < R - dr, in this order in `SleeveMesh.springs`. The
# solver computes each block as a shifted difference of the grid (`cloth.py`).
SPRING_GRID = (
    (STRETCH, 0, 1),  # around each ring
    (STRETCH, 1, 0),  # between consecutive rows
    (SHEAR, 1, 1),  # the two diagonals of each quad
    (SHEAR, 1, -1),
    (BEND, 0, 2),  # skip-one along each ring (the seam row's: the stiff hem)
    (BEND, 2, 0),  # skip-one across rows
)

# Per-env material and shape parameters (GarmentConfig fields a batch may vary, e.g. for system
# identification or randomisation); the others fix the mesh topology.
MATERIAL_FIELDS = (
    "stretch_stiffness",
    "shear_stiffness",
    "bend_stiffness",
    "hem_bend_stiffness",
    "areal_density",
    "friction",
    "damping",
    "opening_radius",
    "grasp_pad_stiffness",
)
# The fields that fix the mesh's connectivity: garments that agree on them share one batch.
TOPOLOGY_FIELDS = ("n_around", "n_rings", "strip_rings", "grasp_half_width", "grasp_pad_reach")


@dataclass(frozen=True)
class GarmentConfig:
    """Gown geometry and material (SI units, see the module doc)."""

    opening_radius: float = 0.11  # m: armhole, ~0.69 m circumference
    cuff_radius: float = 0.075  # m
    length: float = 0.38  # m, armhole to cuff
    n_around: int = 24  # multiple of 4 (bending springs)
    n_rings: int = 19
    strip_width: float = 0.10  # m of gown body around the armhole
    strip_rings: int = 3
    areal_density: float = 0.12  # kg/m^2 (120 g/m^2 woven cotton-poly)
    stretch_stiffness: float = 2.0e4  # N/m per unit width
    shear_stiffness: float = 50.0  # N/m
    bend_stiffness: float = 3.0  # N/m per skip-one spring
    hem_bend_stiffness: float = 1.0e4  # N/m: the stitched seam keeps the armhole round
    # Coulomb coefficient against skin, measured 0.4-0.65. The top of the range: chosen on the
    # validation participants, where 0.5 let the hooked seam slide up and over the fist in
    # every catch and 0.65 holds it (docs/log/results-2026-12.md).
    friction: float = 0.65
    damping: float = 1.0  # 1/s, air drag
    # One pinched seam vertex (2.9 cm of seam), as near a PR2 fingertip as the mesh allows; with
    # the grasp's springs converged (SolverConfig.grasp_sweeps) a wider arc holds the opening so
    # stiffly that the hooked seam rides up over the fist (docs/log/results-2026-12.md,
    # thirteenth session).
    grasp_half_width: int = 0
    # N/m: the fingertip pads around the pinch (module doc) hold each fabric vertex next to a
    # pinched one at its place in the gripper by a spring this stiff; 0: a bare pinch that the
    # opening pivots about.
    grasp_pad_stiffness: float = 0.0
    # grid steps from a pinched vertex that the pads reach (module doc): 1, the fingertips' pads
    grasp_pad_reach: int = 1

    def __post_init__(self) -> None:
        if self.n_around % 4 != 0 or self.n_around < 8:
            raise ValueError(
                f"GarmentConfig.n_around must be a multiple of 4 >= 8, got {self.n_around}"
            )
        if self.n_rings < 4:
            raise ValueError(f"GarmentConfig.n_rings must be >= 4, got {self.n_rings}")
        if self.strip_rings < 0 or (self.strip_rings > 0) != (self.strip_width > 0):
            raise ValueError(
                "GarmentConfig: strip_rings >= 0, and > 0 exactly when strip_width > 0"
            )
        for name in (
            "opening_radius",
            "cuff_radius",
            "length",
            "areal_density",
            "stretch_stiffness",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"GarmentConfig.{name} must be positive, got {value}")
        for name in (
            "shear_stiffness",
            "bend_stiffness",
            "hem_bend_stiffness",
            "damping",
            "grasp_pad_stiffness",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"GarmentConfig.{name} must be >= 0, got {value}")
        if not 0.0 <= self.friction <= 2.0:
            raise ValueError(f"GarmentConfig.friction must lie in [0, 2], got {self.friction}")
        if not 0 <= self.grasp_half_width < self.n_around // 4:
            raise ValueError("GarmentConfig.grasp_half_width must lie in [0, n_around / 4)")
        if not 1 <= self.grasp_pad_reach < self.n_around // 4:
            raise ValueError(
                f"GarmentConfig.grasp_pad_reach must lie in [1, n_around / 4), got "
                f"{self.grasp_pad_reach}"
            )

    def topology(self) -> tuple:
        """What fixes the mesh's connectivity (`TOPOLOGY_FIELDS`): garments that agree here can
        share one batch."""
        return tuple(getattr(self, name) for name in TOPOLOGY_FIELDS)

    def material(self) -> torch.Tensor:
        """The per-env parameters (`MATERIAL_FIELDS`) as a float64 vector."""
        return torch.tensor([float(getattr(self, f)) for f in MATERIAL_FIELDS], dtype=torch.float64)


@dataclass
class SleeveMesh:
    rest_positions: torch.Tensor  # (V, 3) gripper frame
    mass: torch.Tensor  # (V,) kg, lumped
    triangles: torch.Tensor  # (F, 3) long, for rendering and plots
    springs: torch.Tensor  # (E, 2) long: every constraint, as a pair of vertices
    rest: torch.Tensor  # (E,) m
    family: torch.Tensor  # (E,) long, index into SPRING_FAMILIES
    area: torch.Tensor  # (E,) m^2: fabric area a stretch/shear spring stands for (0 for bend)
    stretch_edges: torch.Tensor  # (S, 2) long: the stretch springs, for strain checks
    stretch_rest: torch.Tensor  # (S,)
    rim: torch.Tensor  # (n_around,) long, the armhole seam in order around the opening
    grasp: torch.Tensor  # (G,) long: the pinched patch's n_pinned vertices, then the pads'
    n_pinned: int
    grid: torch.Tensor  # (R, n_around) long: the vertex at row r (strip edge to cuff), column j
    n_around: int
    n_rings: int

    @property
    def n_vertices(self) -> int:
        return self.rest_positions.shape[0]

    @property
    def total_mass(self) -> float:
        return float(self.mass.sum())


def spring_stiffness(mesh: SleeveMesh, cfg: GarmentConfig) -> torch.Tensor:
    """(E,) float64 spring constants [N/m] of a mesh built from ``cfg`` (module doc)."""
    per_area = torch.tensor(
        [cfg.stretch_stiffness, cfg.shear_stiffness, 0.0, 0.0], dtype=torch.float64
    )
    constant = torch.tensor(
        [0.0, 0.0, cfg.bend_stiffness, cfg.hem_bend_stiffness], dtype=torch.float64
    )
    return per_area[mesh.family] * mesh.area / mesh.rest**2 + constant[mesh.family]


def grid_neighbourhood(mask: torch.Tensor, reach: int) -> torch.Tensor:
    """(R, n) grid positions within ``reach`` rows and columns (columns wrap) of a True one."""
    near = mask.clone()
    for dr in range(-reach, reach + 1):
        for dj in range(-reach, reach + 1):
            shifted = mask.roll(dj, 1)
            if dr > 0:
                shifted = torch.cat([shifted.new_zeros(dr, shifted.shape[1]), shifted[:-dr]])
            elif dr < 0:
                shifted = torch.cat([shifted[-dr:], shifted.new_zeros(-dr, shifted.shape[1])])
            near |= shifted
    return near


def build_sleeve(cfg: GarmentConfig) -> SleeveMesh:
    """Builds the gown mesh (sleeve, seam, strip) and its springs (float64 on CPU)."""
    na, nr, ns = cfg.n_around, cfg.n_rings, cfg.strip_rings
    theta = 2 * math.pi * torch.arange(na, dtype=torch.float64) / na
    s = torch.arange(nr, dtype=torch.float64)[:, None] / (nr - 1)
    radius = cfg.opening_radius + (cfg.cuff_radius - cfg.opening_radius) * s
    sleeve = torch.stack(
        [
            (-cfg.length * s).expand(nr, na),
            radius * torch.sin(theta),
            -cfg.opening_radius + radius * torch.cos(theta),
        ],
        dim=-1,
    )
    r_strip = cfg.opening_radius + cfg.strip_width * torch.arange(1, ns + 1)[:, None] / max(ns, 1)
    strip = torch.stack(
        [
            torch.zeros(ns, na, dtype=torch.float64),
            r_strip * torch.sin(theta),
            -cfg.opening_radius + r_strip * torch.cos(theta),
        ],
        dim=-1,
    )
    pos = torch.cat([sleeve.reshape(-1, 3), strip.reshape(-1, 3)])

    # The grid: rows from the gown strip's outer edge to the cuff (each row a ring), n_around
    # columns; `grid[r, j]` is the vertex there.
    rows = [nr * na + (ns - 1 - k) * na for k in range(ns)] + [i * na for i in range(nr)]
    grid = torch.tensor(rows)[:, None] + torch.arange(na)
    R = len(rows)
    seam_row = ns  # the armhole seam's row

    def vid(row: int, j: torch.Tensor) -> torch.Tensor:
        return grid[row, j % na]

    # Quad (r, j) has corners (r, j), (r, j+1), (r+1, j), (r+1, j+1).
    q00, q01, q10, q11 = grid[:-1], grid[:-1].roll(-1, 1), grid[1:], grid[1:].roll(-1, 1)
    quad_area = 0.5 * (
        torch.linalg.cross(pos[q01] - pos[q00], pos[q10] - pos[q00], dim=-1).norm(dim=-1)
        + torch.linalg.cross(pos[q10] - pos[q11], pos[q01] - pos[q11], dim=-1).norm(dim=-1)
    )  # (R-1, na)
    zero_row = torch.zeros(1, na, dtype=torch.float64)
    # Fabric area each spring of a `SPRING_GRID` block stands for (module doc).
    areas = {
        (0, 1): 0.5 * (torch.cat([zero_row, quad_area]) + torch.cat([quad_area, zero_row])),
        (1, 0): 0.5 * (quad_area + quad_area.roll(1, 1)),
        (1, 1): quad_area,
        (1, -1): quad_area.roll(1, 1),
    }
    pairs, families, area = [], [], []
    for family, dr, dj in SPRING_GRID:
        a = grid[: R - dr]
        b = grid[dr:].roll(-dj, 1)
        fam = torch.full(a.shape, family)
        if family == BEND and dr == 0:
            fam[seam_row] = HEM_BEND
        pairs.append(torch.stack([a, b], -1).reshape(-1, 2))
        families.append(fam.reshape(-1))
        area.append(areas.get((dr, dj), torch.zeros(a.shape, dtype=torch.float64)).reshape(-1))
    springs, family, area = torch.cat(pairs), torch.cat(families), torch.cat(area)
    rest = (pos[springs[:, 0]] - pos[springs[:, 1]]).norm(dim=-1)
    stretch = family == STRETCH

    mass = torch.zeros(len(pos), dtype=torch.float64)
    for q in (q00, q01, q10, q11):
        mass.index_add_(0, q.reshape(-1), cfg.areal_density * quad_area.reshape(-1) / 4)
    triangles = torch.cat(
        [torch.stack([q00, q10, q01], -1), torch.stack([q01, q10, q11], -1)]
    ).reshape(-1, 3)

    g = cfg.grasp_half_width
    arc, inner = torch.arange(-g, g + 1), torch.arange(-max(g - 1, 0), max(g - 1, 0) + 1)
    # The seam's top arc, the sleeve just behind it and the gown strip above it, to its edge.
    grasp = [vid(seam_row, arc), vid(seam_row + 1, inner)]
    grasp += [vid(row, inner) for row in range(seam_row)]
    # The pads: every vertex within `grasp_pad_reach` rows and columns (columns wrap) of a
    # pinched one.
    pinned = torch.isin(grid, torch.cat(grasp))
    pads = grid[grid_neighbourhood(pinned, cfg.grasp_pad_reach) & ~pinned]
    return SleeveMesh(
        rest_positions=pos,
        mass=mass,
        triangles=triangles,
        springs=springs,
        rest=rest,
        family=family,
        area=area,
        stretch_edges=springs[stretch],
        stretch_rest=rest[stretch],
        rim=grid[seam_row],
        grasp=torch.cat([*grasp, pads]),
        n_pinned=len(torch.cat(grasp)),
        grid=grid,
        n_around=na,
        n_rings=nr,
    )
