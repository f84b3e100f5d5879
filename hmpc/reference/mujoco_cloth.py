"""Our gown, arm and grasp rebuilt in MuJoCo's flex: the established engine we cross-check with.

Everything comes from hmpc's own configs, so that the two engines simulate the same garment:

- **Mesh.** One MuJoCo body per vertex of `build_sleeve` (``SleeveMesh.rest_positions``), each
  a point mass (``SleeveMesh.mass``) on three world-axis slide joints, joined by a ``dim=2``
  flex of ``SleeveMesh.triangles``. The model's reference configuration (``qpos0``) is the
  sewn, unloaded mesh, so that elasticity is measured from the same rest shape as our springs;
  a trial starts from our settled hanging shape (`settled_sleeve`), set as ``qpos``.
- **Material.** The flex's Saint Venant-Kirchhoff shell (``elastic2d="both"``): membrane
  stiffness per width ``young * thickness`` = ``stretch_stiffness`` (a woven fabric's tensile
  stiffness per width, N/m), Poisson 0 (our springs couple no lateral contraction), and the
  in-plane shear modulus ``shear_stiffness / thickness`` along the weave (MuJoCo's orthotropic
  membrane, material axes from texture coordinates: around the rings and along the sleeve, as
  our springs run). The shell's bending rigidity is ``young * thickness^3 / 12``, so the
  thickness fixes it: by default the thickness at which the shell bends around the rings as our
  sleeve does (`shell_thickness`, ~0.19 mm for the default gown; `ReferenceSettings.thickness`).
  The stitched seam's skip-one springs (``hem_bend_stiffness``), which are a garment feature
  rather than a fabric property, are MuJoCo spatial tendons with that stiffness and rest length.
  Air drag ``damping`` [1/s] is the force ``-m * damping * v`` on every vertex, applied
  explicitly (MuJoCo refuses joint damping on flex vertices; at 1/s times a 1 ms step explicit
  damping is far inside its stable range).
- **Arm.** ``Anthropometry.capsules()`` as static capsule geoms (a sphere where both ends
  coincide), friction ``GarmentConfig.friction``; the flex's radius is our solver's
  ``contact_thickness``, so the cloth keeps the same distance from the skin, but contact is
  triangle against capsule (ours: vertex against capsule).
- **Grasp.** A mocap body is the gripper; each pinned vertex (``grasp[:n_pinned]``) is held to it
  by a ``connect`` equality at the vertex's place in the gripper frame. MuJoCo does not allow a
  flex with elasticity to have vertices on a mocap body (mocap poses carry no velocity for its
  damping), so the vertices stay bodies of their own and the equality carries the load. The pads
  (``grasp[n_pinned:]``, stiffness ``grasp_pad_stiffness``) are zero-length springs to their
  places in the gripper: a fixed tendon per pad and axis (the slide joint itself) of that
  stiffness, whose spring length moves with the gripper (joint stiffness is refused on flex
  vertices too; tendon stiffness is integrated implicitly).
- **Force at the gripper.** The garment's pull on the gripper is minus the equality's constraint
  force on the pinned vertices (``efc_force`` of its rows: the connect residual is the vertex's
  world position minus its place in the gripper, so the three rows are world-frame forces on the
  vertex), plus their mass times acceleration (they move with the gripper; zero at rest and at
  constant velocity), plus the pads' pull ``k (x - target)``. This is the force the gripper
  exerts, read from the same constraint solve that moves the cloth; at rest it is the garment's
  weight (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import ModuleType

import numpy as np
import torch

from hmpc.envs.dressing.anthropometry import Anthropometry
from hmpc.envs.dressing.cloth import SolverConfig
from hmpc.envs.dressing.garment import GarmentConfig, SleeveMesh, build_sleeve


@dataclass(frozen=True)
class ReferenceSettings:
    """MuJoCo's numerics and the one material number our springs do not fix.

    ``thickness`` [m]: the shell's thickness; None: `shell_thickness` of the garment. The
    membrane stiffness per width is held at ``stretch_stiffness`` whatever it is (``young =
    stretch_stiffness / thickness``), so the thickness sets only the bending rigidity
    ``stretch_stiffness * thickness^2 / 12``. Real gown fabric is 0.3-0.5 mm thick but bends far
    more easily than a plate of it (0.5 mm here bends 7x stiffer than our sleeve).
    """

    timestep: float = 1e-3  # s; the discrete integrator is implicit in position: stable at this
    iterations: int = 50  # Newton iterations per step (most steps converge in a few)
    tolerance: float = 1e-8
    thickness: float | None = None  # m, see the class doc
    poisson: float = 0.0
    # s, Rayleigh damping of the shell (MuJoCo's elasticity damping): small, so that membrane
    # ringing does not reach the force readout; air drag is GarmentConfig.damping.
    elastic_damping: float = 1e-4
    # Constraint softness (MuJoCo solref timeconst [s] and solimp) of contacts and of the grasp:
    # stiff, as our projections are (a cloth vertex is light and carries up to 10 N, so the
    # default soft contact would let it sink centimetres into the arm).
    timeconst: float = 2e-3
    solimp: tuple[float, float, float] = (0.99, 0.9999, 0.001)
    elliptic: bool = True  # Coulomb's isotropic friction cone, as ours
    settle_damping: float = 10.0  # 1/s of air drag while settling (our settled_sleeve's)


def ring_bending_rigidity(garment: GarmentConfig) -> float:
    """Bending rigidity [N m] around the armhole's rings of our sleeve's ``bend_stiffness``.

    A skip-one spring of stiffness k across a vertex of a ring of N edges of length l resists
    the change of the turning angle 2 pi / N with the hinge stiffness k l^2 sin^2(pi / N); a
    plate of rigidity D has the hinge stiffness D w / l over the ring spacing w."""
    n = garment.n_around
    edge = 2 * garment.opening_radius * math.sin(math.pi / n)
    spacing = garment.length / (garment.n_rings - 1)
    hinge = garment.bend_stiffness * edge**2 * math.sin(math.pi / n) ** 2
    return hinge * edge / spacing


def shell_thickness(garment: GarmentConfig) -> float:
    """[m] the shell thickness at which membrane stiffness ``young * t = stretch_stiffness`` and
    bending rigidity ``young * t^3 / 12 = ring_bending_rigidity`` both hold (Poisson 0)."""
    return math.sqrt(12 * ring_bending_rigidity(garment) / garment.stretch_stiffness)


@dataclass
class ReferenceStep:
    """One 10 ms control step of the MuJoCo sleeve."""

    gripper_force: np.ndarray  # (3,) garment on gripper [N], mean over the step's substeps
    part_force: dict[str, float]  # |contact force| summed per arm part (fist, forearm, upper_arm)


def _import_mujoco() -> ModuleType:
    """MuJoCo, imported on first use: hmpc itself does not depend on it (the extra does)."""
    try:
        import mujoco
    except ImportError as err:
        raise ImportError("hmpc.reference needs MuJoCo: pip install -e '.[reference]'") from err
    return mujoco


def _fmt(values: np.ndarray | list[float]) -> str:
    return " ".join(f"{float(v):.9g}" for v in np.asarray(values).reshape(-1))


def _hem_springs(mesh: SleeveMesh) -> list[tuple[int, int, float]]:
    """(vertex a, vertex b, rest length) of the seam ring's skip-one springs."""
    rim = mesh.rim.tolist()
    n = len(rim)
    rest = mesh.rest_positions
    return [
        (rim[j], rim[(j + 2) % n], float((rest[rim[j]] - rest[rim[(j + 2) % n]]).norm()))
        for j in range(n)
    ]


def build_xml(
    garment: GarmentConfig,
    arm: Anthropometry,
    settings: ReferenceSettings | None = None,
    solver: SolverConfig | None = None,
) -> str:
    """The MJCF of the gown (in the gripper frame, gripper at the origin) and the arm (torso
    frame); the module doc says what maps to what. ``solver``: our solver's config, for its
    contact thickness and gravity."""
    settings, solver = settings or ReferenceSettings(), solver or SolverConfig()
    mesh = build_sleeve(garment)
    rest = mesh.rest_positions.numpy()
    mass = mesh.mass.numpy()
    pinned = mesh.grasp[: mesh.n_pinned].tolist()
    pads = mesh.grasp[mesh.n_pinned :].tolist()
    hem = _hem_springs(mesh)
    on_hem = {v for a, b, _ in hem for v in (a, b)}
    ref = f"{settings.timeconst:g} 1"
    imp = _fmt(settings.solimp)
    mu = garment.friction
    friction = f"{mu:g} 0.005 0.0001"

    arm_geoms = []
    for name, _part, a, b, radius in arm.capsules():
        if torch.equal(a, b):
            shape = f'type="sphere" pos="{_fmt(a)}" size="{radius:.9g}"'
        else:
            shape = f'type="capsule" fromto="{_fmt(a)} {_fmt(b)}" size="{radius:.9g}"'
        arm_geoms.append(
            f'<geom name="{name}" {shape} friction="{friction}" condim="3" '
            f'solref="{ref}" solimp="{imp}"/>'
        )

    inertia = 1e-10  # kg m^2: point masses on slide joints; MuJoCo still wants an inertia
    bodies = []
    for i, (p, m) in enumerate(zip(rest, mass, strict=True)):
        joints = "".join(
            f'<joint name="v{i}_{axis}" type="slide" axis="{vec}"/>'
            for axis, vec in (("x", "1 0 0"), ("y", "0 1 0"), ("z", "0 0 1"))
        )
        site = f'<site name="s{i}"/>' if i in on_hem else ""
        bodies.append(
            f'<body name="v{i}" pos="{_fmt(p)}"><inertial pos="0 0 0" mass="{m:.9g}" '
            f'diaginertia="{inertia} {inertia} {inertia}"/>{joints}{site}</body>'
        )

    grid = mesh.grid
    texcoord = np.zeros((mesh.n_vertices, 2))
    rows, cols = grid.shape
    for r in range(rows):
        for j in range(cols):
            # u around the rings, v along the sleeve: the weave's axes (module doc)
            texcoord[int(grid[r, j])] = (j / cols, r / (rows - 1))
    thickness = settings.thickness or shell_thickness(garment)
    young = garment.stretch_stiffness / thickness
    # MuJoCo reads shear 0 as "isotropic from young and poisson": a shear-free fabric is ~0
    shear = max(garment.shear_stiffness, 1e-6) / thickness
    flex = (
        f'<flex name="gown" dim="2" radius="{solver.contact_thickness:g}" '
        f'body="{" ".join(f"v{i}" for i in range(mesh.n_vertices))}" '
        f'element="{" ".join(str(int(v)) for v in mesh.triangles.reshape(-1))}" '
        f'texcoord="{_fmt(texcoord)}">'
        f'<contact condim="3" friction="{friction}" selfcollide="none" '
        f'solref="{ref}" solimp="{imp}"/>'
        f'<elasticity young="{young:.9g}" poisson="{settings.poisson:g}" '
        f'shear="{shear:.9g}" thickness="{thickness:.9g}" '
        f'damping="{settings.elastic_damping:g}" elastic2d="both"/>'
        "</flex>"
    )
    tendons = "".join(
        f'<spatial stiffness="{garment.hem_bend_stiffness:g}" springlength="{length:.9g}">'
        f'<site site="s{a}"/><site site="s{b}"/></spatial>'
        for a, b, length in hem
    )
    # The pads: one fixed tendon per pad and axis, the slide joint itself, whose spring length
    # (the pad's place in the gripper) MujocoSleeve moves with the gripper.
    tendons += "".join(
        f'<fixed name="pad{i}_{axis}" stiffness="{garment.grasp_pad_stiffness:g}" '
        f'springlength="0"><joint joint="v{i}_{axis}" coef="1"/></fixed>'
        for i in pads
        for axis in "xyz"
        if garment.grasp_pad_stiffness > 0
    )
    equality = "".join(
        f'<connect body1="v{i}" body2="gripper" anchor="0 0 0" solref="{ref}" solimp="{imp}"/>'
        for i in pinned
    )
    cone = "elliptic" if settings.elliptic else "pyramidal"
    return (
        '<mujoco model="hmpc_gown">'
        f'<option timestep="{settings.timestep:g}" integrator="discrete" solver="Newton" '
        f'iterations="{settings.iterations}" tolerance="{settings.tolerance:g}" cone="{cone}" '
        f'gravity="0 0 {-solver.gravity:g}"/>'
        "<worldbody>"
        + "".join(arm_geoms)
        + '<body name="gripper" mocap="true"/>'
        + "".join(bodies)
        + "</worldbody>"
        + f"<deformable>{flex}</deformable>"
        + f"<tendon>{tendons}</tendon>"
        + f"<equality>{equality}</equality>"
        + "</mujoco>"
    )


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def _yaw_matrix(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class MujocoSleeve:
    """The gown in MuJoCo, driven like our env: a gripper pose per 10 ms control step.

    Example (needs the ``reference`` extra, so not a doctest)::

        sleeve = MujocoSleeve(GarmentConfig(), Anthropometry())
        start = np.array([-0.3, 0.0, 0.3])
        sleeve.reset(sleeve.mesh.rest_positions.numpy() + start, start, 0.0)
        sleeve.step(start + [0.001, 0.0, 0.0], 0.0).gripper_force  # (3,) N, garment on gripper
    """

    def __init__(
        self,
        garment: GarmentConfig,
        arm: Anthropometry,
        settings: ReferenceSettings | None = None,
        solver: SolverConfig | None = None,
        control_dt: float = 0.01,
    ) -> None:
        settings = settings or ReferenceSettings()
        self.garment, self.arm, self.settings = garment, arm, settings
        self.mesh = build_sleeve(garment)
        self._mj = mujoco = _import_mujoco()
        self.model = mujoco.MjModel.from_xml_string(build_xml(garment, arm, settings, solver))
        self.data = mujoco.MjData(self.model)
        self.substeps = max(1, round(control_dt / settings.timestep))
        m, mesh = self.model, self.mesh
        self._rest = mesh.rest_positions.numpy()  # gripper frame, gripper at the origin
        body = np.array([m.body(f"v{i}").id for i in range(mesh.n_vertices)])
        # (V, 3) qpos and dof addresses of each vertex's x, y, z slides
        first = m.body_jntadr[body]
        self._qadr = m.jnt_qposadr[first][:, None] + np.arange(3)
        self._dadr = m.jnt_dofadr[first][:, None] + np.arange(3)
        self._mass = mesh.mass.numpy()
        self._pinned = mesh.grasp[: mesh.n_pinned].numpy()
        self._pads = mesh.grasp[mesh.n_pinned :].numpy()
        if garment.grasp_pad_stiffness == 0:
            self._pads = self._pads[:0]
        self._pad_tendons = np.array(
            [[m.tendon(f"pad{i}_{a}").id for a in "xyz"] for i in self._pads], dtype=int
        ).reshape(-1, 3)
        self._geom_part = {m.geom(name).id: part for name, part, *_ in arm.capsules()}
        self.gripper = np.zeros(3)
        self.yaw = 0.0

    # --- state -----------------------------------------------------------------------------
    def positions(self) -> np.ndarray:
        """(V, 3) vertex positions in the torso frame."""
        return self._rest + self.data.qpos[self._qadr]

    def reset(self, x: np.ndarray, gripper: np.ndarray, yaw: float) -> None:
        """Cloth at ``x`` (V, 3, torso frame) at rest, the gripper at ``gripper``, ``yaw``."""
        self._mj.mj_resetData(self.model, self.data)
        self.data.qpos[self._qadr] = np.asarray(x, dtype=float) - self._rest
        self._place_gripper(np.asarray(gripper, dtype=float), yaw)
        self._mj.mj_forward(self.model, self.data)

    def _targets(self, index: np.ndarray) -> np.ndarray:
        """(n, 3) where the gripper holds vertices ``index`` now (torso frame)."""
        return self.gripper + self._rest[index] @ _yaw_matrix(self.yaw).T

    def _place_gripper(self, gripper: np.ndarray, yaw: float) -> None:
        self.gripper, self.yaw = gripper, float(yaw)
        self.data.mocap_pos[0] = gripper
        self.data.mocap_quat[0] = _yaw_quat(self.yaw)
        if len(self._pads):  # each pad's springs rest at its place in the gripper
            offset = self._targets(self._pads) - self._rest[self._pads]
            self.model.tendon_lengthspring[self._pad_tendons.reshape(-1)] = offset.reshape(-1, 1)

    # --- stepping --------------------------------------------------------------------------
    def _grasp_force(self) -> np.ndarray:
        """(3,) the garment's pull on the gripper in the last substep, less the pinned
        vertices' inertia (module doc)."""
        d = self.data
        rows = np.nonzero(d.efc_type[: d.nefc] == self._mj.mjtConstraint.mjCNSTR_EQUALITY)[0]
        force = -d.efc_force[rows].reshape(-1, 3).sum(0)
        if len(self._pads):
            x = self.positions()[self._pads]
            force += self.garment.grasp_pad_stiffness * (x - self._targets(self._pads)).sum(0)
        return force

    def step(self, gripper: np.ndarray, yaw: float, damping: float | None = None) -> ReferenceStep:
        """Moves the gripper linearly to ``gripper``, ``yaw`` over one control step.

        ``damping`` [1/s] replaces the garment's air drag for this step (settling). The drag
        ``-m damping v`` is applied explicitly: MuJoCo refuses joint damping on flex vertices,
        and at 1/s (or 10/s) times a 1 ms step explicit damping is far inside its stable range.
        """
        m, d = self.model, self.data
        drag = (self.garment.damping if damping is None else damping) * self._mass[:, None]
        start, start_yaw = self.gripper.copy(), self.yaw
        gripper = np.asarray(gripper, dtype=float)
        n, h = self.substeps, m.opt.timestep
        force = np.zeros(3)
        part = dict.fromkeys(("fist", "forearm", "upper_arm"), 0.0)
        pinned = self._dadr[self._pinned]
        for k in range(1, n + 1):
            s = k / n
            self._place_gripper(start + s * (gripper - start), start_yaw + s * (yaw - start_yaw))
            d.qfrc_applied[self._dadr] = -drag * d.qvel[self._dadr]
            v0 = d.qvel[pinned].copy()
            self._mj.mj_step(m, d)
            inertia = (self._mass[self._pinned, None] * (d.qvel[pinned] - v0) / h).sum(0)
            force += self._grasp_force() + inertia
            for name, value in self._part_forces().items():
                part[name] += value
        return ReferenceStep(force / n, {k: v / n for k, v in part.items()})

    def _part_forces(self) -> dict[str, float]:
        """Contact force magnitudes on each arm part, summed over the contacts (our
        ``part_force`` sums per-vertex magnitudes too: opposing pushes add up)."""
        d = self.data
        out = dict.fromkeys(("fist", "forearm", "upper_arm"), 0.0)
        wrench = np.zeros(6)
        for c in range(d.ncon):
            geom = next((int(g) for g in d.contact[c].geom if int(g) in self._geom_part), None)
            if geom is not None:
                self._mj.mj_contactForce(self.model, d, c, wrench)
                out[self._geom_part[geom]] += float(np.linalg.norm(wrench[:3]))
        return out


__all__ = [
    "MujocoSleeve",
    "ReferenceSettings",
    "ReferenceStep",
    "build_xml",
    "ring_bending_rigidity",
    "shell_thickness",
]
