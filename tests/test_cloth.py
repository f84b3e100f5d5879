"""The cloth solver alone: native vs torch backends, a sleeve hooked on a rod (force balance and
strain under load), per-env materials.

The rod is a fixed upright capsule in front of the hanging armhole; the gripper pulls the
garment toward it along +X at 0.1 m/s until the garment's pull reaches 10 N.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from hmpc.envs.dressing.cloth import ClothSolver, Colliders, SolverConfig
from hmpc.envs.dressing.env import settled_sleeve
from hmpc.envs.dressing.garment import GarmentConfig
from hmpc.envs.dressing.native import ptr

DT = 0.01
STEP = torch.tensor([[0.001, 0.0, 0.0]])  # gripper travel per 10 ms step: 0.1 m/s along +X


def rod(batch: int = 1) -> Colliders:
    """An upright rod (radius 2 cm) 20 cm in front of the gripper, through the armhole's plane
    below the hanging seam's bottom."""
    a = torch.tensor([0.20, 0.0, -0.40]).expand(batch, 1, 3).clone()
    b = torch.tensor([0.20, 0.0, -0.10]).expand(batch, 1, 3).clone()
    return Colliders(a, b, torch.full((batch, 1), 0.02))


def hanging(garments: list[GarmentConfig], cfg: SolverConfig) -> tuple[ClothSolver, torch.Tensor]:
    solver = ClothSolver(garments, cfg)
    shapes = [settled_sleeve(g, cfg, 150, "cpu")[0] for g in garments]
    return solver, torch.stack(shapes, 1).contiguous()


# The shipped garment, and the catch design of the eighth round (docs/catch_design.md): eleven
# pinned seam vertices with 100 N/m pads.
GARMENTS = {
    "shipped": GarmentConfig(),
    "wide_hold": GarmentConfig(grasp_half_width=5, grasp_pad_stiffness=100.0),
}


@pytest.fixture(scope="module", params=list(GARMENTS))
def rod_pull(request) -> dict[str, torch.Tensor]:
    """Pull onto the rod until 10 N; per step: travel, gripper force, rod force, strain."""
    cfg = SolverConfig()
    solver, x = hanging([GARMENTS[request.param]], cfg)
    v = torch.zeros_like(x)
    mesh = solver.mesh
    grasp, origin = x[mesh.grasp].clone(), torch.zeros(1, 3)
    log: dict[str, list[torch.Tensor]] = {k: [] for k in ("travel", "grip", "rod", "strain")}
    e = mesh.stretch_edges
    for _ in range(800):
        out = solver.step(x, v, grasp, grasp + STEP, origin, origin + STEP, rod(), DT)
        grasp, origin = grasp + STEP, origin + STEP
        assert not out.diverged.any()
        length = torch.linalg.vector_norm(x[e[:, 0], 0] - x[e[:, 1], 0], dim=-1)
        log["travel"].append(origin[0, 0].clone())
        log["grip"].append(out.gripper_force[0])
        log["rod"].append(out.contact_force[:, 0].sum(0))
        log["strain"].append(length / mesh.stretch_rest - 1)
        if torch.linalg.vector_norm(out.gripper_force[0]) > 10.0:
            break
    result = {k: torch.stack(v) for k, v in log.items()}
    result["weight"] = solver.total_mass * cfg.gravity
    return result


def test_hooked_on_a_rod_the_rod_carries_what_the_gripper_pulls(rod_pull):
    """Quasi-static under load: gripper pull + rod push + weight = 0 on the garment, i.e. the
    garment's pull on the gripper plus its push on the rod equal its weight, within 5 %."""
    grip, push = rod_pull["grip"], rod_pull["rod"]
    force = torch.linalg.vector_norm(grip, dim=-1)
    assert force[-1] > 10.0, "the pull never reached 10 N: the garment did not hook the rod"
    weight = torch.tensor([0.0, 0.0, -float(rod_pull["weight"][0])])
    loaded = force > 5.0
    imbalance = torch.linalg.vector_norm(grip[loaded] + push[loaded] - weight, dim=-1)
    assert (imbalance < 0.05 * force[loaded]).all()
    # The rod really carries the load: most of the pull, along the pull.
    assert push[-1, 0] > 0.8 * force[-1]


def test_hooked_on_a_rod_the_fabric_barely_stretches(rod_pull):
    """Woven fabric (2e4 N/m): the stretch edges stay within a few per cent up to 10 N."""
    strain = rod_pull["strain"]
    assert strain.quantile(0.99, dim=1).max() < 0.03


@pytest.mark.xfail(
    strict=True,
    reason="issue 10's target, not met: 1 -> 10 N takes 9.0 cm (6.7 cm held wide); the opening "
    "turns and folds about the grasp before the fabric to the rod is taut "
    "(docs/log/results-2026-12.md, Physics)",
)
def test_hooked_on_a_rod_the_force_rises_from_1_to_10_n_within_3_cm(rod_pull):
    """A near-inextensible hook: once the garment pulls the grasp with 1 N (its weight is
    0.4 N), 3 cm more travel reach 10 N."""
    force = torch.linalg.vector_norm(rod_pull["grip"], dim=-1)
    travel = rod_pull["travel"]
    assert force[-1] > 10.0, "the pull never reached 10 N: the garment did not hook the rod"
    first = int((force > 1.0).nonzero()[0])
    assert float(travel[-1] - travel[first]) <= 0.03


def jerk_both_backends(
    garments: list[GarmentConfig], cfg: SolverConfig, steps: int, colliders: Colliders
) -> list[tuple[torch.Tensor, list]]:
    """The native and the torch solver from the same hanging garments (settled once, by the
    native solver: with pads, 150 steps of a swinging hang let float32 rounding drift the two
    backends' rest shapes 0.1-0.7 mm apart), while the gripper jerks them along +X at 3 m/s:
    (final positions, every step's result) per backend."""
    _, start = hanging(garments, dataclasses.replace(cfg, backend="native"))
    states = []
    for backend in ("native", "torch"):
        solver = ClothSolver(garments, dataclasses.replace(cfg, backend=backend))
        x, v = start.clone(), torch.zeros_like(start)
        grasp, origin = x[solver.mesh.grasp].clone(), torch.zeros(len(garments), 3)
        fast = STEP.expand(len(garments), 3) * 30
        outs = []
        for _ in range(steps):
            outs.append(
                solver.step(x, v, grasp, grasp + fast, origin, origin + fast, colliders, DT)
            )
            grasp, origin = grasp + fast, origin + fast
        states.append((x, outs))
    return states


@pytest.mark.parametrize("grasp_sweeps", [0, 2])
def test_native_backend_matches_the_torch_reference(grasp_sweeps):
    """The C substep and the torch one take the same steps, in contact and under load (with
    the extra sweeps near the grasp too). They differ by float32 rounding (~1e-5 m after one
    step), which contact with the rod amplifies: up to ~2e-4 m after 12 steps of the
    one-vertex pinch, whose opening swings more freely. (3 m/s reaches the rod in a few steps.)"""
    cfg = SolverConfig(substeps=8, grasp_sweeps=grasp_sweeps)
    garments = [GarmentConfig(), GarmentConfig(friction=0.5)]
    (x_n, out_n), (x_t, out_t) = jerk_both_backends(garments, cfg, 12, rod(2))
    assert (out_n[-1].contact_force.abs().sum() > 0).item(), "no contact: the test tests nothing"
    assert torch.allclose(x_n, x_t, atol=3e-4)
    for a, b in zip(out_n, out_t, strict=True):
        assert torch.allclose(a.gripper_force, b.gripper_force, atol=2e-3, rtol=1e-3)
        assert torch.allclose(a.gripper_torque, b.gripper_torque, atol=1e-3, rtol=1e-3)


def test_native_pads_match_the_torch_reference():
    """The grasp's pads (two stiffnesses in one batch) in both backends, jerked in free air:
    the same steps to float32 rounding (~1e-5 m a step). (In contact with the rod the rounding
    is amplified, as above, the more so with the pads.)"""
    garments = [GarmentConfig(grasp_pad_stiffness=k) for k in (300.0, 20.0)]
    (x_n, out_n), (x_t, out_t) = jerk_both_backends(garments, SolverConfig(substeps=8), 6, far(2))
    assert torch.allclose(x_n, x_t, atol=1e-4)
    for a, b in zip(out_n, out_t, strict=True):
        assert torch.allclose(a.gripper_force, b.gripper_force, atol=1e-3, rtol=1e-3)
        assert torch.allclose(a.gripper_torque, b.gripper_torque, atol=1e-3, rtol=1e-3)
    assert float(out_n[-1].gripper_force.norm(dim=-1).min()) > 0.5  # the jerk loads the pads


def test_every_env_wears_its_own_material():
    """One batch, three garments: weight follows the areal density, stretch the stiffness, and
    an env's result does not depend on its neighbours."""
    base = GarmentConfig()
    heavy = dataclasses.replace(base, areal_density=1.3 * base.areal_density)
    soft = dataclasses.replace(base, stretch_stiffness=0.01 * base.stretch_stiffness)
    cfg = SolverConfig()
    solver, x = hanging([base, heavy, soft], cfg)
    weight = solver.total_mass * cfg.gravity
    assert weight[1] / weight[0] == pytest.approx(1.3, rel=1e-5)
    v = torch.zeros_like(x)
    grasp, origin = x[solver.mesh.grasp].clone(), torch.zeros(3, 3)
    for _ in range(20):
        out = solver.step(x, v, grasp, grasp, origin, origin, far(3), DT)
    # Hanging still: the gripper holds each garment's own weight.
    assert out.gripper_force[:, 2] == pytest.approx(-weight, rel=0.03)
    e = solver.mesh.stretch_edges
    strain = (
        torch.linalg.vector_norm(x[e[:, 0]] - x[e[:, 1]], dim=-1)
        / solver.mesh.stretch_rest[:, None]
    )
    assert (strain[:, 2] - 1).abs().mean() > 5 * (strain[:, 0] - 1).abs().mean()
    # The default env alone, with the same start, takes the same steps.
    alone, x1 = hanging([base], cfg)
    v1 = torch.zeros_like(x1)
    for _ in range(20):
        alone.step(x1, v1, grasp[:, :1], grasp[:, :1], origin[:1], origin[:1], far(1), DT)
    assert torch.allclose(x1[:, 0], x[:, 0], atol=1e-5)


def test_numpy_floats_in_a_garment_step_as_python_floats():
    """Fields a numpy computation wrote (float64 scalars, as a CMA-ES candidate's) give the same
    steps, hooked on the rod where friction and damping act: once they made float64 tensors
    that the C kernels read as float32 bytes and the cloth blew up."""
    base = GarmentConfig()
    numpy_made = dataclasses.replace(
        base, friction=np.float64(base.friction), damping=np.float64(base.damping)
    )
    cfg = SolverConfig()
    ends, steps = [], 800
    for garment in (base, numpy_made):
        solver, x = hanging([garment], cfg)
        v, grasp, origin = torch.zeros_like(x), x[solver.mesh.grasp].clone(), torch.zeros(1, 3)
        for step in range(steps):  # the first pull runs until the rod holds the seam at 3 N
            out = solver.step(x, v, grasp, grasp + STEP, origin, origin + STEP, rod(), DT)
            grasp, origin = grasp + STEP, origin + STEP
            if not ends and torch.linalg.vector_norm(out.gripper_force) > 3.0:
                steps = step + 1
                break
        ends.append((x.clone(), out.gripper_force.clone()))
    assert torch.linalg.vector_norm(ends[0][1]) > 3.0 and not out.diverged.any()
    assert torch.equal(ends[0][0], ends[1][0])
    assert torch.equal(ends[0][1], ends[1][1])


def test_native_kernels_refuse_other_dtypes():
    with pytest.raises(ValueError, match="float32 or int32.*float64"):
        ptr(torch.zeros(3, dtype=torch.float64))


def far(batch: int) -> Colliders:
    """One sphere far from every garment: no contact."""
    end = torch.full((batch, 1, 3), 9.0)
    return Colliders(end, end.clone(), torch.ones(batch, 1))


def test_a_batch_holds_one_topology():
    solver = ClothSolver([GarmentConfig()], SolverConfig(substeps=2))
    with pytest.raises(ValueError, match="topology"):
        solver.set_garments([GarmentConfig(n_around=16)])


def test_bad_solver_settings_are_named():
    with pytest.raises(ValueError, match="substeps"):
        SolverConfig(substeps=0)
    with pytest.raises(ValueError, match="backend"):
        SolverConfig(backend="cuda")
    with pytest.raises(ValueError, match="stretch_stiffness"):
        GarmentConfig(stretch_stiffness=0.0)
