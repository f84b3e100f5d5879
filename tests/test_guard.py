"""The exploration guard: it keeps collection trials off the arm and under its force, in the
simulator, while a random or scripted action pushes toward both."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential

from hmpc import keys
from hmpc.data.guard import GUARDED, ExplorationGuard
from hmpc.envs import DressingConfig
from hmpc.envs.dressing.env import GRIPPER_CLEARANCE
from hmpc.keys import GRIPPER_COLLISION
from hmpc.mpc.scripted import StraightLinePolicy
from hmpc.runtime.rollout import make_env, run_episodes


def _guard(**kw) -> ExplorationGuard:
    args = dict(
        max_force=12.0,
        min_clearance=0.045,
        retreat_speed=0.1,
        workspace_low=(-0.6, -0.45, -0.35),
        workspace_high=(0.75, 0.8, 0.6),
        margin=0.05,
    )
    return ExplorationGuard(**{**args, **kw})


def _td(action, force=(0.0, 0.0, 0.0), pos=(0.0, 0.0, 0.0), clearance=1.0, normal=(0, 0, 1)):
    meas = torch.zeros(1, keys.MEAS_DIM)
    meas[0, keys.POS], meas[0, keys.FORCE] = torch.tensor(pos), torch.tensor(force)
    return TensorDict(
        {
            keys.MEASUREMENT: meas,
            keys.ACTION: torch.tensor([action]),
            keys.ARM_CLEARANCE: torch.tensor([[clearance]]),
            keys.ARM_NORMAL: torch.tensor([normal], dtype=torch.float32),
            ("next", keys.HELD_ACTION): torch.tensor([action]),
        },
        batch_size=[1],
    )


def test_guard_leaves_free_actions_alone():
    td = _guard()(_td([0.1, 0.05, -0.02, 0.01]))
    assert torch.equal(td[keys.ACTION], torch.tensor([[0.1, 0.05, -0.02, 0.01]]))
    assert not td[GUARDED].any()


def test_guard_corrections_and_the_held_action():
    # A snag: follow the garment's pull (F is the garment's force on the gripper), no yaw.
    td = _guard()(_td([0.1, 0.0, 0.0, 0.01], force=(-9.0, 0.0, -12.0)))
    assert torch.allclose(td[keys.ACTION], torch.tensor([[-0.06, 0.0, -0.08, 0.0]]))
    assert torch.equal(td["next", keys.HELD_ACTION], td[keys.ACTION]) and td[GUARDED].all()
    # Close to the arm and heading into it: the inward part becomes a retreat along the normal.
    td = _guard()(_td([0.1, 0.0, -0.2, 0.0], clearance=0.03, normal=(0.0, 0.0, 1.0)))
    assert torch.allclose(td[keys.ACTION], torch.tensor([[0.1, 0.0, 0.1, 0.0]]))
    # At the workspace's +X face: no further +X.
    td = _guard()(_td([0.2, 0.1, 0.0, 0.0], pos=(0.72, 0.0, 0.0)))
    assert torch.equal(td[keys.ACTION], torch.tensor([[0.0, 0.1, 0.0, 0.0]]))


def test_guard_rejects_bad_settings():
    with pytest.raises(ValueError, match="max_force"):
        _guard(max_force=0.0)


def _pull(scenario: str, action, guard: ExplorationGuard | None, steps: int):
    policy = StraightLinePolicy(None, torch.tensor(action))
    # No force stop: each pull is one trial of `steps` steps (a stop would reset the env).
    config = DressingConfig(scenario=scenario, velocity_noise=0.0, force_limit=1e3)
    env = make_env(config, policy, batch_size=1)
    driver = policy if guard is None else TensorDictSequential(policy, guard)
    return run_episodes(env, driver, steps, until_done=False)


def test_guard_keeps_the_gripper_off_the_arm():
    # Straight down from the full-arm start: into the fist and forearm below.
    down = [0.1, 0.0, -0.1, 0.0]
    free = _pull("full_arm", down, None, 250)
    assert free["next", GRIPPER_COLLISION].any()
    guarded = _pull("full_arm", down, _guard(), 250)
    assert guarded["next", keys.ARM_CLEARANCE].min() > GRIPPER_CLEARANCE
    assert guarded[GUARDED].any()
    # The hold is not guarded: on this path, with the gripper held 5.9 cm below the fist, the
    # top of the pinned column (the gown strip pinned 10 cm above the grasp) meets the fist
    # from below, a gripper collision of the hold's (env.HOLD_CLEARANCE) late in the pull.
    assert not guarded["next", GRIPPER_COLLISION][0, :151].any()


def test_guard_keeps_the_held_fabric_off_the_arm_too():
    """With ``min_held_clearance`` the same path keeps the pinned fabric off the arm as well:
    no collision of the hold (which, unguarded, meets the fist from below), held clearance and
    the gripper's both kept."""
    down = [0.1, 0.0, -0.1, 0.0]
    guarded = _pull("full_arm", down, _guard(min_held_clearance=0.02), 250)
    assert not guarded["next", GRIPPER_COLLISION].any()
    assert guarded["next", keys.HELD_CLEARANCE].min() > 0.0
    assert guarded["next", keys.ARM_CLEARANCE].min() > GRIPPER_CLEARANCE
    with pytest.raises(ValueError, match="min_held_clearance"):
        _guard(min_held_clearance=0.0)


def test_guard_backs_off_a_catch_below_its_force():
    # The catch start hooks the seam on the fist; unguarded, |F| passes 10 N (the stop).
    forward = [0.1, 0.0, 0.0, 0.0]
    free = _pull("catch", forward, None, 350)
    f_free = torch.linalg.vector_norm(free["next", keys.MEASUREMENT][..., keys.FORCE], dim=-1)
    assert f_free.max() > 10.0
    guarded = _pull("catch", forward, _guard(max_force=4.0), 350)
    f = torch.linalg.vector_norm(guarded["next", keys.MEASUREMENT][..., keys.FORCE], dim=-1)
    # Loaded and in contact: the guard let the force build to its limit, then held it there.
    assert 3.0 < f.max() < 5.0
    assert guarded["next", keys.PART_FORCE][..., 0].max() > 1.0  # the fist carries the load
