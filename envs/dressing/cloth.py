"""Batched XPBD cloth solver in PyTorch, coupled to capsule colliders and a kinematic grasp.

The solver knows nothing about SAPIEN: colliders arrive as capsule tensors (a sphere is a capsule
with equal ends) and the grasp as target positions for the pinched vertices.

Method (Macklin et al. 2016, 2019): many small substeps with one Gauss-Seidel sweep each, the
sweep graph-coloured so that each colour is one vectorised projection. Forces are honest XPBD
forces: a constraint's force is ``lambda / h^2``, and a collision's force on the arm is
``m * dx / h^2`` for the displacement it applied. This gives exact static force balance (at rest,
gripper force + arm contact force = garment weight) whatever the iteration count.

Pinched vertices are kinematic (inverse mass 0): the force the garment exerts on the gripper is
the sum of the reactions of every constraint that touches them, plus their own weight.

Layout: cloth state is vertex-major, ``(V, B, 3)``, at the API. Inside a step the solver works
component-major, ``(3, V, B)``: every vertex op is a contiguous run over the B envs, and lengths
and dot products are plain arithmetic on the three component planes, which ``torch.compile``
fuses into one vectorised loop per phase (reducing over a trailing dim of 3 is several times
slower, compiled or eager).

A colour is projected per vertex rather than per constraint: each vertex reads its partner in
the colour (a gather), computes the constraint's ``lambda * n`` from its own side and moves by
its own inverse mass. Both ends compute the same update with opposite sign, so this is the same
Gauss-Seidel sweep without a scatter, and since almost every vertex is in every colour the
duplicated length costs little.

``SolverConfig.compile`` (the default) compiles one substep, and the end-of-step outputs, with
inductor (C++ on CPU, so it needs a C++ compiler) the first time a shape is seen, about 30 s on
two cores, and raises if that fails; ``compile=False`` runs the same functions eagerly.
"""

from __future__ import annotations

import types
from collections.abc import Callable, Sequence
from contextlib import nullcontext
from dataclasses import dataclass
from typing import NamedTuple

import torch

from hmpc.envs.dressing.garment import SleeveMesh

Vec3 = tuple[torch.Tensor, torch.Tensor, torch.Tensor]  # x, y, z components of one field
_XYZ = range(3)


@dataclass(frozen=True)
class SolverConfig:
    substeps: int = 20  # per 10 ms control step
    iterations: int = 1  # Gauss-Seidel sweeps per substep
    damping: float = 1.0  # 1/s, air drag on every vertex
    contact_thickness: float = 0.004  # m kept between cloth vertices and skin
    gravity: float = 9.81
    # m/s: above this a vertex has diverged. Contact projection alone can move a vertex a few mm
    # in one 0.5 ms substep (6 m/s spikes that settle the next step, seen in stretched catches);
    # a blow-up runs far past 20 m/s within a step or two.
    max_speed: float = 20.0
    max_penetration: float = 0.02  # m: deeper than this inside the arm has diverged
    compile: bool = True  # torch.compile the substep (see the module doc); raises on failure

    def __post_init__(self) -> None:
        if self.substeps < 1 or self.iterations < 1:
            raise ValueError("SolverConfig.substeps and iterations must be >= 1")
        if not self.contact_thickness >= 0:
            raise ValueError("SolverConfig.contact_thickness must be >= 0")


def _dot(a: Sequence[torch.Tensor], b: Sequence[torch.Tensor]) -> torch.Tensor:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a: Sequence[torch.Tensor], b: Sequence[torch.Tensor]) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _capsule_sdf(
    x: Sequence[torch.Tensor], a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor
) -> tuple[torch.Tensor, Vec3]:
    """Distance (V, B) from points x (3 x (V, B)) to the union of capsules, and unit normals.

    Capsule ends a, b are (3, C, B), radius (C, B). One capsule at a time with a running minimum:
    no (V, B, C, 3) intermediate, and compiled the whole union is one loop. Ties keep the first
    capsule, as ``min`` does.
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


class _Sweep(NamedTuple):
    """The coloured constraints seen from each vertex; colour k of K, vertex v of V.

    A vertex that no constraint of colour k touches is its own partner with rest 0, weight 0
    and denominator 1, so that its update is exactly zero. The ``grasp_*`` fields are the same
    rows for the G pinched vertices, from which the gripper's reaction is computed.
    """

    partner: torch.Tensor  # (K, V) long: the other end of v's constraint in colour k
    coef: torch.Tensor  # (3, K, V, 1): rest length, w_a + w_b + compliance / h^2, own weight
    grasp_partner: torch.Tensor  # (K, G) long
    grasp_coef: torch.Tensor  # (3, K, G, 1): rest, denominator, 1 where g is an end in colour k
    touches_grasp: tuple[bool, ...]  # (K,) whether colour k reacts on the gripper at all


def _substep(
    x: torch.Tensor,
    v: torch.Tensor,
    contact: torch.Tensor,
    force: torch.Tensor,
    torque: torch.Tensor,
    grasp: torch.Tensor,
    gripper: torch.Tensor,
    s: torch.Tensor | float,
    scalars: torch.Tensor | Sequence[float],
    fall: torch.Tensor,
    free: torch.Tensor,
    grasp_index: torch.Tensor,
    sweep: _Sweep,
    capsules: torch.Tensor,
    iterations: int,
) -> tuple[torch.Tensor, ...]:
    """One XPBD substep, a pure function of its inputs so that it compiles as one graph.

    Component-major fields: x, v, contact (3, V, B); force, torque (3, B) accumulators of
    lambda * n on the gripper; grasp (2, 3, G, B) and gripper (2, 3, B) the pinched targets and
    the gripper origin at the start and end of the step, ``s`` this substep's end as a fraction
    of it; scalars h, decay, contact thickness, friction; ``fall`` (3, V, 1) gravity * h on the
    free vertices; capsules (7, C, B) ends a, b and radius. Returns new x, v, contact (sum of the
    collision pass's -dx), force, torque. Few, packed arguments keep the per-call cost down.
    """
    h, decay, thickness, friction = scalars
    target = [grasp[0, i] + s * (grasp[1, i] - grasp[0, i]) for i in _XYZ]
    origin = [gripper[0, i] + s * (gripper[1, i] - gripper[0, i]) for i in _XYZ]
    x_prev = x.unbind(0)
    v = [vi * decay + fi for vi, fi in zip(v.unbind(0), fall.unbind(0), strict=True)]
    x = [(x_prev[i] + v[i] * h).index_copy(0, grasp_index, target[i]) for i in _XYZ]
    rest, denom, weight = sweep.coef.unbind(0)
    grasp_rest, grasp_denom, react = sweep.grasp_coef.unbind(0)
    reaction = [torch.zeros_like(target[0])] * 3  # sum over colours of +lambda * grad_g C
    for _ in range(iterations):
        for k, touches in enumerate(sweep.touches_grasp):
            if touches:
                # Reaction on each kinematic end g: the same arithmetic as below on the G
                # pinched rows only (cheaper than gathering them from the full sweep).
                d = [target[i] - x[i].index_select(0, sweep.grasp_partner[k]) for i in _XYZ]
                length = _dot(d, d).sqrt().clamp_min(1e-9)
                f = (grasp_rest[k] - length) / (length * grasp_denom[k])
                reaction = [reaction[i] + d[i] * f * react[k] for i in _XYZ]
            d = [x[i] - x[i].index_select(0, sweep.partner[k]) for i in _XYZ]
            length = _dot(d, d).sqrt().clamp_min(1e-9)
            # lambda * grad_v C = d * f, with lambda = -C / (w_a + w_b + compliance / h^2)
            f = (rest[k] - length) / (length * denom[k])
            x = [x[i] + weight[k] * (d[i] * f) for i in _XYZ]
    arm = [target[i] - origin[i] for i in _XYZ]  # pinched vertices sit at their targets
    force = force + torch.stack([r.sum(0) for r in reaction])
    torque = torque + torch.stack([t.sum(0) for t in _cross(arm, reaction)])
    # Collision with Coulomb friction against the static arm.
    sdf, normal = _capsule_sdf(x, capsules[0:3], capsules[3:6], capsules[6])
    depth = (thickness - sdf).clamp_min(0.0) * free
    pushed = [x[i] + depth * normal[i] for i in _XYZ]
    # Cancel tangential slip up to mu * normal push.
    slip = [pushed[i] - x_prev[i] for i in _XYZ]
    slip_n = _dot(slip, normal)
    slip_t = [slip[i] - slip_n * normal[i] for i in _XYZ]
    slip_norm = _dot(slip_t, slip_t).sqrt().clamp_min(1e-12)
    limit = friction * depth
    factor = torch.where(slip_norm <= limit, torch.ones_like(limit), limit / slip_norm)
    factor = factor * (depth > 0).to(depth.dtype)
    x_new = [pushed[i] - factor * slip_t[i] for i in _XYZ]
    contact = contact - torch.stack([x_new[i] - x[i] for i in _XYZ])
    v_new = torch.stack([(x_new[i] - x_prev[i]) / h for i in _XYZ])
    return torch.stack(x_new), v_new, contact, force, torque


def _finish(
    x: torch.Tensor,
    v: torch.Tensor,
    contact: torch.Tensor,
    capsules: torch.Tensor,
    scale: torch.Tensor,
    limits: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The step's contact force (V, B, 3) and divergence flags (B,).

    ``contact`` (3, V, B) is the sum of the collision passes' -dx, ``scale`` (V,) is m / (n h^2),
    x, v (3, V, B) are the final state and ``limits`` holds max_speed^2 and -max_penetration.
    """
    finite = torch.isfinite(x).all(0).all(0) & torch.isfinite(v).all(0).all(0)
    fast = _dot(v, v).amax(0) > limits[0]
    sdf, _ = _capsule_sdf(torch.nan_to_num(x), capsules[0:3], capsules[3:6], capsules[6])
    deep = sdf.amin(0) < limits[1]
    contact = (contact * scale[:, None]).movedim(0, -1).contiguous()
    return contact, ~finite | fast | deep


_COMPILED: dict[tuple, Callable[..., tuple]] = {}


def _compiled(fn: Callable[..., tuple], key: tuple) -> Callable[..., tuple]:
    """fn compiled for one shape signature, once per process (compiling on its first call).

    Each signature gets its own copy of the code object: dynamo keeps its compilations per code
    object and, with fullgraph, raises past ``recompile_limit`` (8) of them, which a test run
    over many batch sizes would reach; a private copy also keeps the per-call guard check short.
    """
    key = (fn.__name__, *key)
    compiled = _COMPILED.get(key)
    if compiled is not None:
        return compiled
    code = types.FunctionType(fn.__code__.replace(), fn.__globals__, fn.__name__, fn.__defaults__)
    # Partner indices are built in range by the solver: skip inductor's per-load bounds check.
    compiled = torch.compile(
        code,
        fullgraph=True,
        dynamic=False,
        options={"assert_indirect_indexing": False, "size_asserts": False},
    )
    _COMPILED[key] = compiled
    return compiled


class ClothSolver:
    """Steps B sleeves that share one mesh topology.

    Example:
        >>> import torch
        >>> from hmpc.envs.dressing.garment import GarmentConfig, build_sleeve
        >>> mesh = build_sleeve(GarmentConfig())
        >>> solver = ClothSolver(mesh, SolverConfig(substeps=4, compile=False))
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
        mesh: SleeveMesh,
        cfg: SolverConfig,
        friction: float = 0.5,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
    ):
        self.mesh, self.cfg, self.friction = mesh, cfg, friction
        self.device, self.dtype = torch.device(device), dtype
        V = mesh.n_vertices
        mass = mesh.mass.to(device, dtype)
        grasped = torch.zeros(V, dtype=torch.bool, device=self.device)
        grasped[mesh.grasp.to(self.device)] = True
        self.grasped = grasped
        self.mass = mass
        self.inv_mass = torch.where(grasped, torch.zeros_like(mass), 1.0 / mass)
        self.grasp_index = mesh.grasp.to(self.device)
        self.grasp_weight = float(mesh.mass[mesh.grasp].sum())
        self.gravity = torch.tensor([0.0, 0.0, -cfg.gravity], device=self.device, dtype=dtype)
        self._free = (~grasped).to(dtype)[:, None]  # (V, 1)
        self._limits = torch.tensor(
            [cfg.max_speed**2, -cfg.max_penetration], device=self.device, dtype=dtype
        )
        self._build_sweep(mesh)
        self._sweep_h2: tuple[float, _Sweep] | None = None

    def _build_sweep(self, mesh: SleeveMesh) -> None:
        """Per-vertex (K, V) tables of the colours (see ``_Sweep``)."""
        V, K = mesh.n_vertices, len(mesh.colors)
        dev, dt = self.device, self.dtype
        partner = torch.arange(V, device=dev).repeat(K, 1)
        rest = torch.zeros(K, V, dtype=dt, device=dev)
        wsum = torch.ones(K, V, dtype=dt, device=dev)
        comp = torch.zeros(K, V, dtype=dt, device=dev)
        weight = torch.zeros(K, V, dtype=dt, device=dev)
        touches: list[bool] = []
        for k, c in enumerate(mesh.colors):
            a, b = c.a.to(dev), c.b.to(dev)
            ends = torch.cat([a, b])
            if ends.unique().numel() != ends.numel():
                raise ValueError(f"mesh colour {k} ({c.family}) has constraints sharing a vertex")
            # A constraint between two pinched vertices can never move: drop it.
            keep = ~(self.grasped[a] & self.grasped[b])
            a, b = a[keep], b[keep]
            for u, w in ((a, b), (b, a)):
                partner[k, u] = w
                rest[k, u] = c.rest.to(dev, dt)[keep]
                comp[k, u] = c.compliance.to(dev, dt)[keep]
                wsum[k, u] = self.inv_mass[a] + self.inv_mass[b]
                weight[k, u] = self.inv_mass[u]
            touches.append(bool(self.grasped[a].any() or self.grasped[b].any()))
        touched = partner != torch.arange(V, device=dev)
        react = (touched & self.grasped)[:, self.grasp_index].to(dt)
        self._partner, self._touches = partner, tuple(touches)
        self._rest, self._weight, self._react = rest, weight, react
        self._wsum, self._compliance = wsum, comp

    def _sweep(self, h2: float) -> _Sweep:
        """The sweep's tables for substep length h (cached: the denominators depend on h^2)."""
        if self._sweep_h2 is None or self._sweep_h2[0] != h2:
            g = self.grasp_index
            denom = self._wsum + self._compliance / h2
            coef = torch.stack([self._rest, denom, self._weight])[..., None]
            grasp_coef = torch.stack([self._rest[:, g], denom[:, g], self._react])[..., None]
            sweep = _Sweep(
                self._partner, coef, self._partner[:, g].contiguous(), grasp_coef, self._touches
            )
            self._sweep_h2 = (h2, sweep)
        return self._sweep_h2[1]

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
        h2 = h * h
        decay = float(torch.exp(torch.tensor(-cfg.damping * h)))
        V, B = x.shape[:2]
        sweep = self._sweep(h2)
        cm = lambda t: t.movedim(-1, 0).contiguous()  # noqa: E731  (..., 3) -> (3, ...)
        xs, vs, contact = cm(x), cm(v), x.new_zeros(3, V, B)
        force, torque = x.new_zeros(3, B), x.new_zeros(3, B)
        grasp = torch.stack([cm(grasp_from), cm(grasp_to)])
        gripper = torch.stack([cm(gripper_from), cm(gripper_to)])
        a, b, r = colliders._component_major()
        capsules = torch.cat([a, b, r[None]])  # (7, C, B)
        fall = self.gravity[:, None, None] * (h * self._free)  # (3, V, 1)
        scalars: torch.Tensor | list[float] = [h, decay, cfg.contact_thickness, self.friction]
        fractions: list[torch.Tensor] | list[float] = [k / n for k in range(1, n + 1)]
        substep, finish, strict = _substep, _finish, nullcontext()
        if cfg.compile:
            # 0-d tensors, not Python floats, so that a new dt, damping or friction (or the
            # next substep) reuses the compiled kernels instead of specialising on the value.
            scalars = torch.tensor(scalars, device=x.device, dtype=x.dtype)
            fractions = list(torch.tensor(fractions, device=x.device, dtype=x.dtype).unbind())
            key = (
                V,
                B,
                grasp_from.shape[0],
                capsules.shape[1],
                x.device,
                x.dtype,
                torch.get_num_threads(),
                sweep.touches_grasp,
                cfg.iterations,
            )
            substep, finish = _compiled(_substep, key), _compiled(_finish, key)
            # Compiling happens in the first call: make a failure raise, never run eagerly.
            strict = torch._dynamo.config.patch(suppress_errors=False)
        with strict:
            for s in fractions:
                xs, vs, contact, force, torque = substep(
                    xs,
                    vs,
                    contact,
                    force,
                    torque,
                    grasp,
                    gripper,
                    s,
                    scalars,
                    fall,
                    self._free,
                    self.grasp_index,
                    sweep,
                    capsules,
                    cfg.iterations,
                )
            contact, diverged = finish(
                xs, vs, contact, capsules, self.mass / (n * h2), self._limits
            )
        x.copy_(xs.movedim(0, -1))
        v.copy_(vs.movedim(0, -1))
        scale = 1.0 / (n * h2)
        force = (force * scale).T.contiguous()
        torque = (torque * scale).T.contiguous()
        # Weight of the pinched patch hangs on the gripper directly.
        force[:, 2] -= self.grasp_weight * cfg.gravity
        return StepResult(force, torque, contact, diverged)
