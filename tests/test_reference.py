"""The MuJoCo cross-check (hmpc.reference): the mesh conversion, and both engines on the catch.

The slow test replays the straight catch pull (0.1 m/s along +X from the catch start, first
validation arm) in our simulator and in MuJoCo's flex. Measured on the defaults when it was
written (docs/simulator.md, "Cross-check against MuJoCo"): at rest ours holds 98.4 % of the
garment's weight, MuJoCo 100.0 %; ours passes 1 N / 10 N at 0.295 / 0.350 m of travel, MuJoCo
at 0.288 / 0.346 m, both with the fist carrying the load, 13 cm before the elbow's X. The bounds
below leave room for a changed garment: within 5 % of the weight, 10 N at least 5 cm before the
elbow's X, and the engines' 10 N points within 3 cm of each other.
"""

from __future__ import annotations

from xml.etree import ElementTree

import numpy as np
import pytest
import torch

mujoco = pytest.importorskip("mujoco")

from hmpc.envs.dressing.anthropometry import Anthropometry  # noqa: E402
from hmpc.envs.dressing.cloth import SolverConfig  # noqa: E402
from hmpc.envs.dressing.garment import GarmentConfig, build_sleeve  # noqa: E402
from hmpc.reference import compare  # noqa: E402
from hmpc.reference.mujoco_cloth import (  # noqa: E402
    MujocoSleeve,
    ReferenceSettings,
    build_xml,
    shell_thickness,
)
from hmpc.runtime.participants import load_participants  # noqa: E402


@pytest.fixture(scope="module")
def arm() -> Anthropometry:
    return load_participants("recipes/participants.yaml", "validation")[0]


def test_mesh_conversion(arm: Anthropometry) -> None:
    """The MuJoCo model is our mesh: vertices, triangles, masses, grasp, seam, arm, material."""
    garment = GarmentConfig()
    mesh = build_sleeve(garment)
    sleeve = MujocoSleeve(garment, arm)
    m = sleeve.model
    assert m.nflex == 1 and m.flex_vertnum[0] == mesh.n_vertices
    elements = m.flex_elem[: m.flex_elemnum[0] * 3].reshape(-1, 3)
    np.testing.assert_array_equal(elements, mesh.triangles.numpy())
    bodies = m.flex_vertbodyid[: mesh.n_vertices]
    np.testing.assert_allclose(m.body_pos[bodies], mesh.rest_positions.numpy(), atol=1e-9)
    np.testing.assert_allclose(m.body_mass[bodies], mesh.mass.numpy(), rtol=1e-6)
    # the pinned vertices are held at their places in the gripper (a mocap body at the origin)
    assert m.neq == mesh.n_pinned
    pinned = mesh.grasp[: mesh.n_pinned].numpy()
    np.testing.assert_array_equal(m.eq_obj1id, bodies[pinned])
    np.testing.assert_allclose(m.eq_data[:, 3:6], mesh.rest_positions.numpy()[pinned], atol=1e-9)
    # the seam's skip-one springs, at their rest lengths and stiffness
    assert m.ntendon == garment.n_around
    np.testing.assert_allclose(m.tendon_stiffness, garment.hem_bend_stiffness)
    # the arm's capsules and spheres, and the material
    assert m.ngeom == len(arm.capsules())
    np.testing.assert_allclose(m.geom_size[:, 0], [c[-1] for c in arm.capsules()])
    thickness = shell_thickness(garment)
    assert 1e-4 < thickness < 3e-4  # m: bends around the rings as our sleeve does
    shell = ElementTree.fromstring(build_xml(garment, arm)).find("deformable/flex/elasticity")
    t = float(shell.get("thickness"))
    assert t == pytest.approx(thickness)
    assert float(shell.get("young")) * t == pytest.approx(garment.stretch_stiffness)
    assert float(shell.get("shear")) * t == pytest.approx(garment.shear_stiffness)
    assert m.flex_radius[0] == pytest.approx(SolverConfig().contact_thickness)
    assert m.flex_friction[0, 0] == pytest.approx(garment.friction)
    # one control step from the rest shape: the gripper feels a finite pull
    start = np.array([-0.3, 0.0, 0.3])
    sleeve.reset(mesh.rest_positions.numpy() + start, start, 0.0)
    out = sleeve.step(start, 0.0)
    assert np.isfinite(out.gripper_force).all() and out.gripper_force[2] < 0


# The catch design of docs/catch_design.md's eighth round: the shipped fabric held by eleven
# pinned seam vertices with 100 N/m pads, the ridge fist, the seam 3 cm low. Measured: 1 -> 10
# N over 2.7 cm ours, 2.5 cm MuJoCo; 10 N at 0.217 / 0.198 m of travel.
RIDGE = {"fingers": 1, "finger_radius": 0.015, "finger_wrap": 3.14, "finger_lift": -0.01}
DESIGN_I = {
    "garment": {"grasp_half_width": 5, "grasp_pad_stiffness": 100.0},
    "participant": RIDGE,
    "start_offset": [0.0, 0.0, -0.03],
}


@pytest.mark.slow
@pytest.mark.parametrize("design", [{}, DESIGN_I], ids=["shipped", "design_I"])
def test_both_engines_hold_the_weight_and_hook_on_the_straight_catch(
    arm: Anthropometry, design: dict
) -> None:
    import dataclasses

    config = compare.scenario_config("catch", design, velocity_noise=0.0)
    arm = dataclasses.replace(arm, **design.get("participant", {}))
    path = compare.scripted_path(config, arm, "straight")
    ours = compare.replay_ours(config, arm, path)
    ref = compare.replay_mujoco(config, arm, path, len(ours.force), ReferenceSettings())
    weight = float(build_sleeve(config.garment).mass.sum()) * config.solver.gravity
    elbow_x = float(arm.joints()["elbow"][0])
    tens = []
    for trace in (ours, ref):
        rest = np.asarray(trace.untared_at_rest)
        assert abs(-rest[2] - weight) < 0.05 * weight, trace.engine
        assert np.abs(rest[:2]).max() < 0.01 * weight, trace.engine
        summary = compare.summarize(trace, path, arm)
        assert summary["hooked_on_the_fist"], (trace.engine, summary)
        ten = summary["first_above_10N"]
        assert ten["x_from_fist_m"] < elbow_x - float(arm.fist_center[0]) - 0.05, summary
        tens.append(ten["travel_m"])
        if design:  # the design's steep hook, in both engines
            assert summary["rise_1_to_10N_m"] < 0.035, (trace.engine, summary)
        force = np.linalg.norm(np.asarray(trace.force), axis=-1)
        assert torch.isfinite(torch.from_numpy(force)).all()
    assert abs(tens[0] - tens[1]) < 0.03, tens


def test_pads_are_springs_to_the_gripper(arm: Anthropometry) -> None:
    """With grasp pads, each pad vertex is pulled to its place in the gripper by a tendon per
    axis of the pads' stiffness, which moves with the gripper."""
    garment = GarmentConfig(grasp_pad_stiffness=200.0)
    mesh = build_sleeve(garment)
    sleeve = MujocoSleeve(garment, arm)
    n_pads = len(mesh.grasp) - mesh.n_pinned
    assert sleeve.model.ntendon == garment.n_around + 3 * n_pads
    start = np.array([-0.3, 0.0, 0.3])
    sleeve.reset(mesh.rest_positions.numpy() + start, start, 0.0)
    sleeve.step(start + [0.001, 0.0, 0.0], 0.0)
    pads = mesh.grasp[mesh.n_pinned :].numpy()
    spring = sleeve.model.tendon_lengthspring[garment.n_around :, 0].reshape(-1, 3)
    np.testing.assert_allclose(spring, np.tile(start + [0.001, 0.0, 0.0], (len(pads), 1)))
