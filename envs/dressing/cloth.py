"""Batched XPBD cloth solver coupled to capsule colliders and a kinematic grasp.

The solver knows nothing about SAPIEN: colliders arrive as capsule tensors (a sphere is a capsule
with equal ends) and the grasp as target positions for the pinched vertices.

Method (Macklin et al. 2016, 2019, "small steps"): many short substeps with one Gauss-Seidel
sweep each over the garment's springs (`garment.SleeveMesh.springs`), graph-coloured so that
each colour is one vectorised pass, then the collision pass. Each spring has the compliance
``1 / k`` of the fabric's measured stiffness (`garment.spring_stiffness`), so stretch, shear and
bending are material parameters, not iteration artefacts: with 2e4 N/m woven fabric and 80
substeps of 0.125 ms a hooked seam carries 10 N at a few per cent of strain (measured on the
hook tests in tests/test_cloth.py), where 20 substeps left 25 %. Where the whole load funnels
into the pinch, one sweep leaves the largest residual (the seam edge leaving the grasp, ~11 % at
a 10 N elbow stop); ``SolverConfig.grasp_sweeps`` (default 2) adds sweeps over the springs near
the grasp, which bring it to ~5 %.

Forces are honest XPBD forces and keep Newton's third law exactly: a constraint's force is
``lambda * grad C / h^2``, so the garment's pull on the gripper is the sum of the reactions on the
pinched vertices (plus their weight), and the cloth's push on the arm is ``m dx / h^2`` of the
collision pass. At rest gripper and arm forces add up to the garment's weight, and loaded on a
rod the rod carries what the gripper pulls (tests).

Per-env materials: every env has its own spring compliances, rest lengths, masses, friction and
damping (`ClothSolver.set_garments`), so a batch can hold a system-identification population.

Backends. ``native`` (the CPU default) runs the whole substep in C (`cloth_kernels.c`, built
once per machine by `native.py`): with the envs as the innermost, contiguous dimension every
loop vectorises, and nothing compiles per batch size. ``torch`` runs the same substep in torch
operations on any device; it is the reference the native one is tested against.

Layout: at the API cloth state is vertex-major ``(V, B, 3)`` in mesh order. Inside a step the
vertices are in grid order (`SleeveMesh.grid`: row r, column j) as ``(V, 3, B)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from hmpc.envs.dressing import native
from hmpc.envs.dressing.garment import (
    SPRING_GRID,
    TOPOLOGY_FIELDS,
    GarmentConfig,
    SleeveMesh,
    build_sleeve,
    grid_neighbourhood,
    spring_stiffness,
)

Vec3 = tuple[torch.Tensor, torch.Tensor, torch.Tensor]  # x, y, z components of one field
_XYZ = range(3)


@dataclass(frozen=True)
class SolverConfig:
    substeps: int = 80  # per 10 ms control step, one Gauss-Seidel sweep each
    contact_thickness: float = 0.004  # m kept between cloth vertices and skin
    gravity: float = 9.81
    # m/s: above this a vertex has diverged. Contact projection alone can move a vertex a few mm
    # in one substep; a blow-up runs far past 20 m/s within a step or two.
    max_speed: float = 20.0
    max_penetration: float = 0.02  # m: deeper than this inside the arm has diverged
    # Extra sweeps per substep over the springs near the grasp, where the garment's whole load
    # funnels into the pinch and one sweep leaves the largest residual strain; `grasp_reach`:
    # grid steps (rows or columns) from a pinched vertex that both ends of such a spring lie in.
    grasp_sweeps: int = 2
    grasp_reach: int = 2
    # "native": the C substep (CPU, float32); "torch": the same substep in torch operations (any
    # device; the reference); "auto": native on the CPU, torch elsewhere.
    backend: str = "auto"

    def __post_init__(self) -> None:
        if self.substeps < 1:
            raise ValueError(f"SolverConfig.substeps must be >= 1, got {self.substeps}")
        if self.grasp_sweeps < 0 or self.grasp_reach < 1:
            raise ValueError("SolverConfig: grasp_sweeps must be >= 0 and grasp_reach >= 1")
        if not self.contact_thickness >= 0:
            raise ValueError("SolverConfig.contact_thickness must be >= 0")
        if self.backend not in ("auto", "native", "torch"):
            raise ValueError(
                f"SolverConfig.backend must be 'auto', 'native' or 'torch', got {self.backend!r}"
            )


def _dot(a: Sequence[torch.Tensor], b: Sequence[torch.Tensor]) -> torch.Tensor:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a: Sequence[torch.Tensor], b: Sequence[torch.Tensor]) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _capsule_sdf(
    x: Sequence[torch.Tensor], a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor
) -> tuple[torch.Tensor, Vec3]:
    """Distance (V, B) from points x (3 x (V, B)) to the union of capsules, and unit normals.

    Capsule ends a, b are (3, C, B), radius (C, B). One capsule at a time with a running minimum:
    no (V, B, C, 3) intermediate. Ties keep the first capsule, as ``min`` does.
    """
    best: list[torch.Tensor] = []  # sdf, d (3), dist of the nearest capsule so far
    for c in range(a.shape[1]):
        ac = (a[0, c], a[1, c], a[2, c])
        ab = (b[0, c] - ac[0], b[1, c] - ac[1], b[2, c] - ac[2])
        ax = [x[i] - ac[i] for i in _XYZ]
        t = (_dot(ax, ab) / _dot(ab, ab).clamp_min(1e-12)).clamp(0.0, 1.0)
        d = [ax[i] - t * ab[i] for i in _XYZ]
        dist = _dot(d, d).sqrt()
        cand = [dist - radius[c], *d, dist]
        if not best:
            best = cand
        else:
            closer = cand[0] < best[0]
            best = [torch.where(closer, new, old) for new, old in zip(cand, best, strict=True)]
    sdf, d0, d1, d2, dist = best
    dist = dist.clamp_min(1e-9)
    return sdf, (d0 / dist, d1 / dist, d2 / dist)


@dataclass
class Colliders:
    """Capsules per env: ends ``a``, ``b`` (B, C, 3), radius (B, C)."""

    a: torch.Tensor
    b: torch.Tensor
    radius: torch.Tensor

    def signed_distance(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Distance (V, B) from points x (V, B, 3) to the union's surface, and unit normals."""
        sdf, normal = _capsule_sdf(x.unbind(-1), *self._component_major())
        return sdf, torch.stack(normal, -1)

    def _component_major(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Ends (3, C, B) and radius (C, B), the layout the solver computes in."""
        return (
            self.a.permute(2, 1, 0).contiguous(),
            self.b.permute(2, 1, 0).contiguous(),
            self.radius.T.contiguous(),
        )


@dataclass
class StepResult:
    gripper_force: torch.Tensor  # (B, 3) garment on gripper, mean over the substeps
    gripper_torque: torch.Tensor  # (B, 3) about the gripper origin
    contact_force: torch.Tensor  # (V, B, 3) cloth on arm per vertex, mean over the substeps
    diverged: torch.Tensor  # (B,) bool


def _colours(R: int, n: int) -> list[tuple[int, int, torch.Tensor]]:
    """Every colour of the sweep, in sweep order: (block, colour, first ends (m,) in grid
    positions); a block of `SPRING_GRID` splits in two colours that share no vertex (the rule
    of cloth_kernels.c: by (j / dj) % 2 along a ring, by (r / dr) % 2 across rows)."""
    out = []
    for blk, (_, dr, dj) in enumerate(SPRING_GRID):
        r, j = torch.meshgrid(torch.arange(R - dr), torch.arange(n), indexing="ij")
        colour = (j // dj) % 2 if dr == 0 else (r // dr) % 2
        for c in (0, 1):
            out.append((blk, c, (r * n + j)[colour == c]))
    return out


def _torch_substep(
    solver: ClothSolver,
    x: torch.Tensor,
    v: torch.Tensor,
    target: torch.Tensor,
    origin: torch.Tensor,
    h: float,
    alpha: torch.Tensor,
    capsules: torch.Tensor,
    contact: torch.Tensor,
    react: torch.Tensor,
    pad_inv_denom: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """`cloth_kernels.c`'s xpbd_substep in torch operations; the same arguments and updates."""
    cfg = solver.cfg
    free, w = solver._free_mask, solver._w
    x_prev = x.clone()
    v = v * torch.exp(-solver.damping * h)
    v[:, 2] -= cfg.gravity * h
    x = torch.where(free, x + v * h, target)
    for a, q, e, sign_a, sign_q in solver._sweep:
        d = x[q] - x[a]
        length = torch.linalg.vector_norm(d, dim=1, keepdim=True).clamp_min(1e-9)
        wa, wq = w[a], w[q]
        denom = wa + wq + alpha[e]
        s = torch.where(denom > 0, -(length - solver._rest[e]) / (denom * length), 0.0)
        sd = s * d
        ga, gq = sign_a * sd, sign_q * sd  # reactions on pinned ends (0 elsewhere)
        react[:3] += (ga + gq).sum(0)
        ra, rq = (x[a] - origin).unbind(1), (x[q] - origin).unbind(1)
        react[3:] += (
            torch.stack(_cross(ra, ga.unbind(1)), 1) + torch.stack(_cross(rq, gq.unbind(1)), 1)
        ).sum(0)
        x = x.index_add(0, a, -wa * sd).index_add(0, q, wq * sd)
    # The pads: zero-length springs from their targets (cloth_kernels.c's project_pads).
    if solver._n_pads:
        pads = solver._pads
        g = pad_inv_denom * (x[pads] - target[pads])  # (S, 3, B); pad_inv_denom (S, 1, B)
        react[:3] += g.sum(0)
        r = (target[pads] - origin).unbind(1)
        react[3:] += torch.stack(_cross(r, g.unbind(1)), 1).sum(0)
        x = x.index_add(0, pads, -w[pads] * g)
    # Collision with Coulomb friction against the static arm.
    xs = x.unbind(1)
    sdf, normal = _capsule_sdf(xs, capsules[0:3], capsules[3:6], capsules[6])
    depth = (cfg.contact_thickness - sdf).clamp_min(0.0) * free[:, 0]
    out = [xs[i] + depth * normal[i] for i in _XYZ]
    slip = [out[i] - x_prev[:, i] for i in _XYZ]
    slip_n = _dot(slip, normal)
    slip_t = [slip[i] - slip_n * normal[i] for i in _XYZ]
    slip_norm = _dot(slip_t, slip_t).sqrt().clamp_min(1e-12)
    limit = solver.friction * depth
    factor = torch.where(slip_norm <= limit, torch.ones_like(limit), limit / slip_norm)
    factor = factor * (depth > 0).to(depth.dtype)
    pushed = torch.stack([out[i] - factor * slip_t[i] for i in _XYZ], 1)
    contact -= pushed - x
    return pushed, (pushed - x_prev) / h


class ClothSolver:
    """Steps B garments that share one mesh topology, each with its own material.

    Example:
        >>> import torch
        >>> from hmpc.envs.dressing.garment import GarmentConfig, build_sleeve
        >>> garment = GarmentConfig()
        >>> mesh = build_sleeve(garment)
        >>> solver = ClothSolver([garment], SolverConfig(substeps=4))
        >>> x = mesh.rest_positions.float()[:, None].clone(); v = torch.zeros_like(x)
        >>> target = x[mesh.grasp].clone()
        >>> end = torch.full((1, 1, 3), 9.0)
        >>> far = Colliders(end, end, torch.full((1, 1), 0.05))
        >>> out = solver.step(x, v, target, target, torch.zeros(1, 3), torch.zeros(1, 3), far, 0.01)
        >>> out.gripper_force.shape
        torch.Size([1, 3])
    """

    def __init__(
        self,
        garments: Sequence[GarmentConfig],
        cfg: SolverConfig,
        device: torch.device | str = "cpu",
    ):
        self.cfg = cfg
        self.device = torch.device(device)
        backend = cfg.backend
        if backend == "auto":
            backend = "native" if self.device.type == "cpu" else "torch"
        if backend == "native" and self.device.type != "cpu":
            raise ValueError("SolverConfig.backend='native' runs on the CPU only")
        self.backend = backend
        self.mesh = build_sleeve(garments[0])
        self.topology = garments[0].topology()
        mesh = self.mesh
        R, n = mesh.grid.shape
        V = R * n
        # Grid position p holds mesh vertex grid[p]; position_of[vertex] is the inverse.
        self._grid = mesh.grid.flatten().to(self.device)
        position_of = torch.empty_like(mesh.grid.flatten())
        position_of[mesh.grid.flatten()] = torch.arange(V)
        self._position_of = position_of.to(self.device)
        pinned = torch.zeros(V, dtype=torch.bool)
        pinned[position_of[mesh.grasp[: mesh.n_pinned]]] = True
        self._pinned = pinned.to(self.device)
        # Grid positions of the held vertices (pinned, then pads), whose targets step() takes.
        self._grasp_positions = position_of[mesh.grasp].to(self.device)
        self._pads = position_of[mesh.grasp[mesh.n_pinned :]].to(self.device)
        self._pads_native = self._pads.to(torch.int32).cpu().contiguous()
        self._free = (~pinned).float().to(self.device)  # (V,)
        self._free_mask = (~self._pinned)[:, None, None]  # (V, 1, 1) bool
        starts = torch.cumsum(torch.tensor([0] + [(R - dr) * n for _, dr, _ in SPRING_GRID]), 0)
        near = grid_neighbourhood(pinned.reshape(R, n), cfg.grasp_reach).flatten()
        self._sweep, table = [], []
        # The full sweep, then `grasp_sweeps` more over the colours' springs near the grasp
        # (each colour still shares no vertex, so both backends keep Gauss-Seidel's order).
        colours = _colours(R, n)
        sign = lambda p, s: (pinned[p].float() * s)[:, None, None].to(self.device)  # noqa: E731
        dev = lambda t: t.to(self.device)  # noqa: E731
        for sweep in range(1 + cfg.grasp_sweeps):
            for blk, _, first in colours:
                dr, dj = SPRING_GRID[blk][1:]
                r, j = first // n, first % n
                q = (r + dr) * n + (j + dj) % n
                e = starts[blk] + first
                keep = ~(pinned[first] & pinned[q])
                if sweep > 0:
                    keep &= near[first] & near[q]
                    if not keep.any():
                        continue
                a, q, e = first[keep], q[keep], e[keep]
                self._sweep.append((dev(a), dev(q), dev(e), sign(a, -1.0), sign(q, 1.0)))
                pin = pinned[a].int() + 2 * pinned[q].int()
                table.append(torch.stack([a, q, e, pin], -1))
        # The native sweep's rows (a, q, e, pinned end: 0 none, 1 a, 2 q), in sweep order.
        self._table = torch.cat(table).to(torch.int32).contiguous()
        self._limits = torch.tensor([cfg.max_speed**2, -cfg.max_penetration], device=self.device)
        self.set_garments(list(garments))

    def set_garments(self, garments: Sequence[GarmentConfig]) -> None:
        """Gives every env its garment (one topology): springs, masses, friction, damping."""
        for g in garments:
            if g.topology() != self.topology:
                raise ValueError(
                    f"garment topology {g.topology()} differs from the solver's {self.topology} "
                    f"({', '.join(TOPOLOGY_FIELDS)} must match in one batch)"
                )
        self.garments = list(garments)
        meshes = [_mesh(g) for g in garments]
        dev = self.device
        grid = self._grid.cpu()
        k = torch.stack(
            [spring_stiffness(m, g) for m, g in zip(meshes, garments, strict=True)], -1
        )  # (E, B)
        self._compliance = (1.0 / k).float().to(dev).contiguous()  # m/N
        self._rest = torch.stack([m.rest for m in meshes], -1).float().to(dev).contiguous()
        mass = torch.stack([m.mass[grid] for m in meshes], -1).float().to(dev)  # (V, B)
        self.mass = mass
        self._w = torch.where(self._pinned[:, None], 0.0, 1.0 / mass).contiguous()
        if self.backend == "torch":
            self._rest = self._rest[:, None]  # (E, 1, B)
            self._w = self._w[:, None]  # (V, 1, B)
        # float32 whatever the fields hold (a numpy float64 would make a float64 tensor).
        self.friction = torch.tensor(
            [float(g.friction) for g in garments], dtype=torch.float32, device=dev
        )
        self.damping = torch.tensor(
            [float(g.damping) for g in garments], dtype=torch.float32, device=dev
        )
        # (B,) summed in float64: torch's float32 reduction order depends on the batch's size,
        # and an env's force must not (one env replayed alone reads what it reads in a batch)
        self.grasp_weight = mass[self._pinned].double().sum(0).float()
        self._pad_stiffness = torch.tensor(
            [g.grasp_pad_stiffness for g in garments], dtype=torch.float32, device=dev
        )  # (B,) N/m
        # Without pads in any env the substep skips their pass (it would add only zeros).
        self._n_pads = len(self._pads) if bool((self._pad_stiffness > 0).any()) else 0
        self._inv_denom: tuple[float, torch.Tensor, torch.Tensor] | None = None
        self.total_mass = mass.sum(0)

    def _inverse_denominator(self, h: float) -> tuple[torch.Tensor, torch.Tensor]:
        """(E, B) 1 / (w_a + w_q + compliance / h^2) of every constraint (0 if both pinned),
        and (S, B) the pads' k h^2; cached per substep length (the materials reset the cache).

        A pad moves its vertex by w k h^2 of its offset each substep, so that at rest it pulls
        with exactly k * offset (a spring's 1 / (w + compliance / h^2) would add w h^2 to its
        static compliance: 7 % softer at 300 N/m); up to k = m / h^2 (~4,500 N/m at 80 substeps),
        where the pad becomes a pin."""
        if self._inv_denom is None or self._inv_denom[0] != h:
            a, q, e = (self._table[:, i].long() for i in range(3))
            w = self._w.reshape(self._w.shape[0], -1)  # (V, B) on either backend
            out = torch.zeros_like(self._compliance)
            out[e] = 1.0 / (w[a] + w[q] + self._compliance[e] / (h * h))
            pads = torch.minimum(self._pad_stiffness * h * h, 1.0 / w[self._pads])
            self._inv_denom = (h, out.contiguous(), pads.contiguous())
        return self._inv_denom[1], self._inv_denom[2]

    @property
    def batch_size(self) -> int:
        return len(self.garments)

    def step(
        self,
        x: torch.Tensor,
        v: torch.Tensor,
        grasp_from: torch.Tensor,
        grasp_to: torch.Tensor,
        gripper_from: torch.Tensor,
        gripper_to: torch.Tensor,
        colliders: Colliders,
        dt: float,
    ) -> StepResult:
        """Advances x, v (V, B, 3) in place by ``dt``.

        The pinched vertices move linearly from ``grasp_from`` to ``grasp_to`` (G, B, 3) and the
        gripper origin (the torque reference) from ``gripper_from`` to ``gripper_to`` (B, 3); the
        colliders are static over the step.
        """
        cfg = self.cfg
        n = cfg.substeps
        h = dt / n
        V, B = x.shape[:2]
        if B != self.batch_size:
            raise ValueError(f"cloth state has batch {B}, the solver's garments {self.batch_size}")

        def to_grid(t: torch.Tensor) -> torch.Tensor:  # (V, B, 3) mesh order -> (V, 3, B) grid
            return t[self._grid].permute(0, 2, 1).contiguous()

        def pinned_grid(t: torch.Tensor) -> torch.Tensor:  # (G, B, 3) -> (V, 3, B), 0 off it
            return t.new_zeros(V, 3, B).index_copy_(0, self._grasp_positions, t.permute(0, 2, 1))

        xs, vs = to_grid(x), to_grid(v)
        contact = torch.zeros_like(xs)
        react = x.new_zeros(6, B)
        grasp0, grasp1 = pinned_grid(grasp_from), pinned_grid(grasp_to)
        a, b, r = colliders._component_major()
        capsules = torch.cat([a, b, r[None]]).contiguous()  # (7, C, B)
        if self.backend == "native":
            lib, ptr = native.kernels(), native.ptr
            decay = torch.exp(-self.damping * h).contiguous()
            origin0, origin1 = gripper_from.T.contiguous(), gripper_to.T.contiguous()
            scratch, origin = torch.empty_like(xs), torch.empty_like(origin0)
            inv_denom, pad_inv_denom = self._inverse_denominator(h)
            lib.xpbd_step(
                V, B, len(self._table), ptr(self._table), ptr(inv_denom),
                ptr(self._rest), ptr(self._w), ptr(self._free), self._n_pads,
                ptr(self._pads_native), ptr(pad_inv_denom), ptr(grasp0), ptr(grasp1),
                ptr(origin0), ptr(origin1), n, h, cfg.gravity * h, ptr(decay),
                ptr(self.friction), cfg.contact_thickness, capsules.shape[1], ptr(capsules),
                ptr(xs), ptr(vs), ptr(scratch), ptr(origin), ptr(contact), ptr(react),
            )  # fmt: skip
        else:
            pad_inv_denom = self._inverse_denominator(h)[1][:, None]  # (S, 1, B)
            for k in range(1, n + 1):
                s = k / n
                target = grasp0 + s * (grasp1 - grasp0)
                origin = (gripper_from + s * (gripper_to - gripper_from)).T
                alpha = (self._compliance / (h * h))[:, None]
                xs, vs = _torch_substep(
                    self,
                    xs,
                    vs,
                    target,
                    origin,
                    h,
                    alpha,
                    capsules,
                    contact,
                    react,
                    pad_inv_denom,
                )
        contact, diverged = _finish(
            xs, vs, contact, capsules, self.mass / (n * h * h), self._limits, self._pinned
        )

        def to_mesh(t: torch.Tensor) -> torch.Tensor:  # (V, 3, B) grid -> (V, B, 3) mesh order
            return t.permute(0, 2, 1)[self._position_of]

        x.copy_(to_mesh(xs))
        v.copy_(to_mesh(vs))
        react = react / (n * h * h)
        force, torque = react[:3].T.contiguous(), react[3:].T.contiguous()
        # Weight of the pinched patch hangs on the gripper directly.
        force[:, 2] -= self.grasp_weight * cfg.gravity
        return StepResult(force, torque, to_mesh(contact).contiguous(), diverged)


def _finish(
    x: torch.Tensor,
    v: torch.Tensor,
    contact: torch.Tensor,
    capsules: torch.Tensor,
    scale: torch.Tensor,
    limits: torch.Tensor,
    pinned: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The step's contact force (V, 3, B) and divergence flags (B,).

    ``contact`` is the sum of the collision passes' -dx, ``scale`` (V, B) is m / (n h^2),
    x, v (V, 3, B) are the final state and ``limits`` holds max_speed^2 and -max_penetration.
    The depth test skips the ``pinned`` (V,) vertices: they never collide, so one inside the arm
    is the gripper's hold driven into it (the env's gripper collision), not a divergence.
    """
    finite = torch.isfinite(x).all(0).all(0) & torch.isfinite(v).all(0).all(0)
    fast = (v * v).sum(1).amax(0) > limits[0]
    sdf, _ = _capsule_sdf(torch.nan_to_num(x).unbind(1), capsules[0:3], capsules[3:6], capsules[6])
    deep = sdf.masked_fill(pinned[:, None], torch.inf).amin(0) < limits[1]
    return contact * scale[:, None], ~finite | fast | deep


_MESHES: dict[GarmentConfig, SleeveMesh] = {}


def _mesh(garment: GarmentConfig) -> SleeveMesh:
    """The mesh of one garment (cached: a batch usually repeats a few garments many times)."""
    if garment not in _MESHES:
        _MESHES[garment] = build_sleeve(garment)
    return _MESHES[garment]
