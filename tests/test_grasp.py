"""The gown's grasp: the pads' spring law, force and moment balance, what the pads are for.

A hanging garment at rest is the loaded state these are checked in: the pinched vertices, the
pads and the springs next to them carry the whole garment, and what the gripper reports must be
what Hooke's law and the garment's weight say it carries.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch

from hmpc.envs.dressing.cloth import ClothSolver, Colliders, SolverConfig
from hmpc.envs.dressing.env import settled_sleeve
from hmpc.envs.dressing.garment import GarmentConfig, build_sleeve

DT = 0.01
HELD = GarmentConfig(grasp_pad_stiffness=300.0)


def far() -> Colliders:
    end = torch.full((1, 1, 3), 9.0)
    return Colliders(end, end.clone(), torch.ones(1, 1))


def hang(garment: GarmentConfig, steps: int = 300, grasp_sweeps: int = 2):
    """The settled garment held still for ``steps`` more steps: solver, positions, last step.
    Strong air drag (which changes no static force) stills it sooner."""
    cfg = SolverConfig(grasp_sweeps=grasp_sweeps)
    garment = dataclasses.replace(garment, damping=10.0)
    solver = ClothSolver([garment], cfg)
    x = settled_sleeve(garment, cfg, 300, "cpu")[0][:, None].contiguous().clone()
    v = torch.zeros_like(x)
    target = solver.mesh.rest_positions[solver.mesh.grasp].float()[:, None].contiguous()
    origin = torch.zeros(1, 3)
    for _ in range(steps):
        out = solver.step(x, v, target, target, origin, origin, far(), DT)
    return solver, x[:, 0].double(), out


def test_the_pads_are_the_first_ring_around_the_pinch():
    mesh = build_sleeve(GarmentConfig())
    pinned, pads = mesh.grasp[: mesh.n_pinned], mesh.grasp[mesh.n_pinned :]
    assert len(set(pinned.tolist()) & set(pads.tolist())) == 0
    # The pinched column (3 strip rows, the seam's top vertex, the sleeve's next ring) and every
    # grid neighbour of it: columns -1 and +1 of those rows and of the next sleeve ring, and that
    # ring's column 0.
    assert len(pinned) == 5 and len(pads) == 2 * 6 + 1
    gap = torch.cdist(mesh.rest_positions[pads], mesh.rest_positions[pinned]).amin(1)
    assert gap.max() < 0.06  # one grid step: 2.1 cm along the sleeve to 5.5 cm on the strip


def test_a_wider_pad_reach_adds_the_next_rings_and_keeps_the_pinch():
    """`grasp_pad_reach` r: the pads are every vertex within r grid steps of a pinched one, so
    reach 2 holds the first ring and the second one round it, the pinch unchanged."""
    near = build_sleeve(GarmentConfig())
    wide = build_sleeve(GarmentConfig(grasp_pad_reach=2))
    assert torch.equal(near.grasp[: near.n_pinned], wide.grasp[: wide.n_pinned])
    pads_near = set(near.grasp[near.n_pinned :].tolist())
    pads_wide = set(wide.grasp[wide.n_pinned :].tolist())
    # 5 pinned rows of one column (strip to sleeve; the strip's edge is the grid's first row):
    # reach 2 spans columns -2..2 and two more sleeve rings, 5 x 7 vertices
    assert pads_near < pads_wide and len(pads_wide) == 5 * 7 - 5
    assert GarmentConfig(grasp_pad_reach=2).topology() != GarmentConfig().topology()


@pytest.mark.parametrize("reach", [1, 3])
def test_the_gripper_carries_the_weight_with_the_pads_sharing_it(reach):
    """Static balance with stiff pads: the gripper reports the whole gown's weight, of which
    the pads' springs (k * offset from their place in the gripper) carry a good share: a pad
    pull that the reaction bookkeeping missed would show as a missing weight. Reach 3 puts
    several dozen vertices in the pads."""
    garment = dataclasses.replace(HELD, grasp_pad_stiffness=1000.0, grasp_pad_reach=reach)
    solver, x, out = hang(garment)
    mesh = solver.mesh
    assert x.isfinite().all()
    weight = float(solver.total_mass[0]) * 9.81
    assert float(out.gripper_force[0, 2]) == pytest.approx(-weight, rel=0.03)
    pads = mesh.grasp[mesh.n_pinned :]
    pad_pull = garment.grasp_pad_stiffness * (x[pads] - mesh.rest_positions[pads]).sum(0)
    assert -float(pad_pull[2]) > 0.3 * weight, "the pads carry little load: nothing tested"


def test_the_gripper_torque_balances_the_weights_moment():
    """At rest the garment's pull on the gripper has the moment of its weight about the grasp's
    origin: sum over vertices of r x m g (the pads' moments included)."""
    solver, x, out = hang(HELD)
    mass = solver.mesh.mass.double()
    g = torch.tensor([0.0, 0.0, -9.81], dtype=torch.float64)
    moment = torch.linalg.cross(x, mass[:, None] * g.expand_as(x)).sum(0)
    assert torch.allclose(out.gripper_torque[0].double(), moment, atol=0.03 * moment.norm())


def test_pads_hold_the_opening_upright_where_a_bare_pinch_lets_it_tilt():
    """The pads' purpose: hung from one bare pinched vertex the armhole tilts about it (its
    bottom swings ~12 cm along X from its top); held by the pads it hangs nearer its sewn plane
    (x = const) and so reaches lower."""
    tilt, drop = {}, {}
    for name, garment in {"bare": GarmentConfig(), "pads": HELD}.items():
        x = settled_sleeve(garment, SolverConfig(), 300, "cpu")[0]
        rim = x[build_sleeve(garment).rim]
        tilt[name] = float(rim[:, 0].max() - rim[:, 0].min())
        drop[name] = float(-rim[:, 2].min())
    assert tilt["bare"] > 0.11 and tilt["pads"] < 0.8 * tilt["bare"]
    assert drop["pads"] > drop["bare"] + 0.01


def test_a_bad_pad_stiffness_is_named():
    with pytest.raises(ValueError, match="grasp_pad_stiffness"):
        GarmentConfig(grasp_pad_stiffness=-1.0)
    with pytest.raises(ValueError, match="grasp_pad_stiffness"):
        GarmentConfig(grasp_pad_stiffness=float("nan"))
    with pytest.raises(ValueError, match="grasp_pad_reach"):
        GarmentConfig(grasp_pad_reach=0)


def test_the_fingers_lie_across_the_fists_front_with_grooves_between():
    """Curled fingers (thumb up): capsules along Y, flush with the fist's front, one above the
    other, touching, so that the front has a groove between neighbours; the bare fist has none."""
    from hmpc.envs.dressing.anthropometry import Anthropometry

    bare = Anthropometry()
    arm = Anthropometry(fingers=3, finger_radius=0.013)
    caps = arm.capsules()
    assert len(caps) == len(bare.capsules()) + 3
    fingers = [c for c in caps if c[0].startswith("finger")]
    assert all(part == "fist" for _, part, *_ in fingers)
    front = arm.fist_center[0] - arm.fist_radius
    for _, _, a, b, r in fingers:
        assert float(a[0] - r) == pytest.approx(front) and float(b[0] - r) == pytest.approx(front)
        assert float(a[1]) < 0 < float(b[1]) and float(a[2]) == pytest.approx(float(b[2]))
    heights = sorted(float(a[2]) for _, _, a, _, _ in fingers)
    gaps = [round(hi - lo, 6) for lo, hi in zip(heights, heights[1:], strict=False)]
    assert gaps == [0.026, 0.026]
    with pytest.raises(ValueError, match="fingers"):
        Anthropometry(fingers=5)
    with pytest.raises(ValueError, match="beyond the fist's height"):
        Anthropometry(fingers=4, finger_radius=0.02)


def test_lifted_fingers_leave_the_fists_lower_front_bare():
    """finger_lift raises the whole finger stack: one lifted finger is a ridge above the fist's
    centre with nothing below it; a stack lifted past the fist's top is refused."""
    import math

    from hmpc.envs.dressing.anthropometry import Anthropometry

    centred = Anthropometry(fingers=2, finger_radius=0.013)
    lifted = Anthropometry(fingers=2, finger_radius=0.013, finger_lift=0.01)
    for (_, _, a, b, _), (_, _, la, lb, _) in zip(
        centred.capsules()[1:3], lifted.capsules()[1:3], strict=True
    ):
        assert torch.allclose(la - a, torch.tensor([0, 0, 0.01], dtype=torch.float64))
        assert torch.allclose(lb - b, torch.tensor([0, 0, 0.01], dtype=torch.float64))
    ridge = Anthropometry(fingers=1, finger_radius=0.015, finger_wrap=math.pi, finger_lift=0.025)
    segments = [c for c in ridge.capsules() if c[0].startswith("finger")]
    lowest = min(float(end[2]) - r for _, _, a, b, r in segments for end in (a, b))
    assert lowest == pytest.approx(0.01)  # the fist's front below z = +1 cm is bare
    with pytest.raises(ValueError, match="beyond the fist's height"):
        Anthropometry(fingers=1, finger_radius=0.015, finger_lift=0.05)
    with pytest.raises(ValueError, match="beyond the fist's height"):
        Anthropometry(fingers=1, finger_lift=float("nan"))


def test_wrapped_fingers_curl_round_the_fist_with_grooves_all_along():
    """finger_wrap > 0: each finger a polyline of capsules whose joints lie on the fist's
    surface, spanning the wrap symmetrically about the front, so the grooves between
    neighbours keep their depth (finger_radius) round the fist's sides."""
    import math

    from hmpc.envs.dressing.anthropometry import FINGER_SEGMENTS, Anthropometry

    arm = Anthropometry(
        fingers=2, finger_radius=0.013, finger_wrap=math.pi, fist_center=(0.1, 0, 0)
    )
    fingers = [c for c in arm.capsules() if c[0].startswith("finger")]
    assert len(fingers) == 2 * FINGER_SEGMENTS
    fist = torch.tensor(arm.fist_center, dtype=torch.float64)
    for _, _, a, b, r in fingers:
        for end in (a, b):
            assert float(torch.linalg.norm((end - fist)[:2])) == pytest.approx(arm.fist_radius)
        assert float(a[2]) == pytest.approx(float(b[2])) and r == 0.013
    ends = torch.stack([c[2] for c in fingers] + [c[3] for c in fingers]) - fist
    angles = torch.atan2(ends[:, 1], -ends[:, 0])
    assert float(angles.min()) == pytest.approx(-math.pi / 2)
    assert float(angles.max()) == pytest.approx(math.pi / 2)
    with pytest.raises(ValueError, match="finger_wrap"):
        Anthropometry(fingers=2, finger_wrap=-0.1)
    for other in (arm, Anthropometry(), Anthropometry(fingers=3)):
        assert other.n_capsules == len(other.capsules())


def test_an_arm_of_another_finger_count_is_refused_by_name():
    from hmpc.envs import DressingConfig, DressingEnv
    from hmpc.envs.dressing.anthropometry import Anthropometry

    env = DressingEnv(DressingConfig(participant=Anthropometry(fingers=0)), batch_size=1)
    with pytest.raises(ValueError, match="fingers"):
        env.set_participants([Anthropometry(fingers=2)])
    with pytest.raises(ValueError, match="finger_wrap"):
        env.set_participants([Anthropometry(finger_wrap=1.0, fingers=1)])
