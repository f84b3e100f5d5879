"""Pictures of a trial: the sleeve's quads, PNG key frames and the animated GIF."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from hmpc.envs import DressingConfig
from hmpc.envs.dressing.garment import GarmentConfig, build_sleeve
from hmpc.eval.render import (
    capsule_polygons,
    cloth_quads,
    keyframe_steps,
    record_trial,
    render_trajectory,
)
from hmpc.mpc.scripted import StraightLinePolicy
from hmpc.runtime.rollout import make_env

ROOT = Path(__file__).parents[1]


def test_quads_join_grid_neighbours_and_cover_the_mesh():
    mesh = build_sleeve(GarmentConfig())
    rows, around = mesh.grid.shape
    quads = cloth_quads(mesh.grid)
    assert quads.shape == ((rows - 1) * around, 4)
    where = {int(v): (r, j) for r in range(rows) for j in range(around) for v in [mesh.grid[r, j]]}
    for quad in quads.tolist():
        corners = [where[v] for v in quad]
        for (r0, j0), (r1, j1) in zip(corners, corners[1:] + corners[:1], strict=True):
            step = (abs(r1 - r0), min((j1 - j0) % around, (j0 - j1) % around))
            assert step in ((0, 1), (1, 0)), f"quad {quad}: corners not grid neighbours"
    assert set(quads.unique().tolist()) == set(range(mesh.n_vertices))
    # Each interior edge is shared by exactly two quads (a closed tube around, open at ends).
    edges = torch.cat([quads[:, [i, (i + 1) % 4]] for i in range(4)]).sort(1).values
    _, counts = edges.unique(dim=0, return_counts=True)
    assert counts.max() == 2 and (counts == 1).sum() == 2 * around  # the two open rims


def test_capsule_polygons_lie_on_the_capsule_surface():
    a, b, r = torch.tensor([0.0, 0.0, 0.0]), torch.tensor([0.3, 0.0, 0.0]), 0.04
    pts = torch.as_tensor(capsule_polygons(a, b, r)).reshape(-1, 3)
    t = (pts[:, 0] / 0.3).clamp(0, 1)
    distance = (pts - t[:, None] * (b - a).double()).norm(dim=-1)
    assert torch.allclose(distance, torch.full_like(distance, r), atol=1e-9)
    sphere = torch.as_tensor(capsule_polygons(a, a, r)).reshape(-1, 3)
    assert torch.allclose(sphere.norm(dim=-1), torch.full((len(sphere),), r, dtype=torch.float64))


def test_keyframes_are_evenly_spaced_and_checked():
    assert keyframe_steps(30, 4) == [0, 10, 20, 30]
    assert keyframe_steps(30, [5, 30, -1]) == [5, 30, 30]
    with pytest.raises(ValueError, match="outside"):
        keyframe_steps(30, [31])


def test_a_straight_trial_renders_to_png_and_gif(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    policy = StraightLinePolicy.from_recipe("recipes/mpc.yaml")
    env = make_env(DressingConfig(scenario="full_arm"), policy, batch_size=2, seed=0)
    traj = record_trial(env, policy, max_steps=30, env_index=1, controller="straight line")
    assert traj.steps == 30 and traj.cloth.shape == (31, env.base_env.mesh.n_vertices, 3)
    # The recorded cloth is env 1's: its last frame is the simulator's state now.
    assert torch.equal(traj.cloth[-1], env.base_env.cloth_positions()[1])
    assert torch.allclose(
        traj.gripper_position[1:, 0] - traj.gripper_position[:-1, 0],
        torch.full((30,), 0.1 * 0.01),
        atol=2e-5,
    )  # 0.1 m/s, velocity noise

    paths = render_trajectory(traj, tmp_path, keyframes=[0, 30], gif=True, every=5, dpi=60)
    pngs, gif = paths[:-1], paths[-1]
    assert [p.name for p in pngs] == [
        "full_arm_straight_line_t0000.png",
        "full_arm_straight_line_t0030.png",
    ]
    first = np.asarray(Image.open(pngs[0]).convert("RGB"), dtype=float)
    last = np.asarray(Image.open(pngs[1]).convert("RGB"), dtype=float)
    for image in (first, last):
        assert image.std() > 10.0  # not blank
    assert np.abs(first - last).mean() > 0.5  # the sleeve moved between them
    with Image.open(gif) as animation:
        assert animation.format == "GIF"
        assert animation.n_frames == 7  # steps 0, 5, ..., 30
        animation.seek(animation.n_frames - 1)
        assert np.asarray(animation.convert("RGB"), dtype=float).std() > 10.0
