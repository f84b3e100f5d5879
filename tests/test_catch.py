"""The catch scenario on validation arms: the straight pull hooks the fist, and ducking under it
in time dresses (issue 26's checks of the scenario, at the shipped physics)."""

from __future__ import annotations

import pytest
import torch

from hmpc import keys
from hmpc.envs import DressingConfig, DressingEnv
from hmpc.eval.scenario_check import straight_pulls
from hmpc.keys import GRIPPER_COLLISION
from hmpc.runtime.participants import load_participants

ARMS = load_participants("recipes/participants.yaml", "validation")[:3]


def test_the_straight_pull_hooks_every_fist():
    rows = straight_pulls("catch", ARMS)
    for row in rows:
        assert row["stopped_at_10N"] and row["hooked_on_the_fist"], row
        assert not row["sim_error"]
        assert row["from_elbow_x"] < 0  # stopped before the elbow's X: caught, not dressed
        # The slack the hook takes up before it loads (docs/catch_design.md): measured from
        # the garment's first touch of the fist, and longer than the rise from 1 to 10 N.
        assert row["touch_to_1N_cm"] > row["rise_1_to_10N_cm"] > 0


@pytest.fixture(scope="module")
def ducked():
    """A scripted path: 8 cm straight down before the opening reaches the fist, then +X at the
    paper's 0.1 m/s until the trial ends (success: the elbow's X, under 10 N, arm inside)."""
    env = DressingEnv(DressingConfig(scenario="catch", velocity_noise=0.0), batch_size=len(ARMS))
    env.set_participants(ARMS)
    td = env.reset()
    done = torch.zeros(len(ARMS), dtype=torch.bool)
    success = torch.zeros_like(done)
    peak = torch.zeros(len(ARMS))
    down = torch.tensor([0.0, 0.0, -0.1, 0.0]).expand(len(ARMS), -1)
    forward = torch.tensor([0.1, 0.0, 0.0, 0.0]).expand(len(ARMS), -1)
    for t in range(1500):
        td[keys.ACTION] = down if t < 80 else forward
        nxt = env.step(td)["next"]
        force = torch.linalg.vector_norm(nxt[keys.MEASUREMENT][:, keys.FORCE], dim=-1)
        peak = torch.where(done, peak, torch.maximum(peak, force))
        success |= ~done & nxt[keys.SUCCESS][:, 0]
        done |= nxt["done"][:, 0]
        if done.all():
            break
        td = nxt
    return done, success, peak


def test_ducking_under_the_fist_in_time_dresses_every_arm(ducked):
    done, success, peak = ducked
    assert done.all() and success.all()
    assert peak.max() < 10.0


# The fifth round's design point (docs/catch_design.md): the third round's garment, a ridge
# over the fist's bare lower front, and the seam met 3 cm below the fist's centre.
RIDGE_GARMENT = {
    "opening_radius": 0.095,
    "cuff_radius": 0.07,
    "grasp_half_width": 2,
    "grasp_pad_stiffness": 1000.0,
    "strip_width": 0.2,
    "strip_rings": 5,
    "shear_stiffness": 500.0,
    "bend_stiffness": 30.0,
}
RIDGE = {"fingers": 1, "finger_radius": 0.015, "finger_wrap": 3.14, "finger_lift": -0.01}


# The eighth round's (docs/catch_design.md): the shipped fabric and opening, held by eleven
# pinned seam vertices (150 deg of the armhole) with 100 N/m pads, the same ridge and start.
WIDE_HOLD_GARMENT = {"grasp_half_width": 5, "grasp_pad_stiffness": 100.0}


def _ridge_arms() -> list:
    """The ARMS with the ridge fist."""
    import dataclasses

    return [dataclasses.replace(a, **RIDGE) for a in ARMS]


def _ridge_design(garment: dict) -> dict:
    """Simulator overrides: ``garment``, the ridge fist, the catch's seam 3 cm low."""
    return {"garment": garment, "participant": RIDGE, "start_offset": [0.0, 0.0, -0.03]}


def _ridge_catch(garment: dict) -> tuple[DressingEnv, list]:
    """A noise-free catch env of the ridge arms in :func:`_ridge_design`."""
    arms = _ridge_arms()
    config = DressingConfig.from_dict(
        {"scenario": "catch", "velocity_noise": 0.0, **_ridge_design(garment)}
    )
    env = DressingEnv(config, batch_size=len(arms))
    env.set_participants(arms)
    return env, arms


def _late_duck(trigger: float, drop: float = 0.04, garment: dict = RIDGE_GARMENT) -> torch.Tensor:
    """+X at 0.1 m/s until |F| reaches ``trigger`` N, forward_down (45 deg) for ``drop`` m, then
    +X; returns how far past the fist's X each trial's 10 N stop fired [m]."""
    env, arms = _ridge_catch(garment)
    td = env.reset()
    z0 = td[keys.MEASUREMENT][:, 2].clone()
    phase = torch.zeros(len(arms), dtype=torch.long)  # 0 forward, 1 ducking, 2 forward again
    done = torch.zeros(len(arms), dtype=torch.bool)
    end_x = torch.zeros(len(arms))
    forward = torch.tensor([0.1, 0.0, 0.0, 0.0])
    duck = torch.tensor([0.0707, 0.0, -0.0707, 0.0])
    fist_x = torch.tensor([a.fist_center[0] for a in arms])
    for _ in range(1500):
        m = td[keys.MEASUREMENT]
        force = torch.linalg.vector_norm(m[:, keys.FORCE], dim=-1)
        phase = torch.where((phase == 0) & (force >= trigger), 1, phase)
        phase = torch.where((phase == 1) & (m[:, 2] <= z0 - drop), 2, phase)
        td[keys.ACTION] = torch.where((phase == 1)[:, None], duck, forward)
        nxt = env.step(td)["next"]
        end_x = torch.where(done, end_x, nxt[keys.MEASUREMENT][:, 0] - fist_x)
        done |= nxt["done"][:, 0]
        if done.all():
            break
        td = nxt
    assert done.all()
    return end_x


@pytest.mark.slow  # ~1 min: four catch pulls of 3 arms on the ridge design
def test_a_duck_frees_the_ridge_hook_only_while_its_load_is_small():
    """The horizon effect's physics: ducking at the first 1-2 N gets the seam under the fist
    (the next stop is the elbow's, 25+ cm on), from 4 N it does not (the stop stays at the
    fist); a straight pull stops at the fist too, within 5 cm of its X."""
    straight = _late_duck(trigger=1e9)
    assert (straight < 0.05).all() and (straight > 0).all()
    for early in (1.0, 2.0):
        assert (_late_duck(early) > 0.2).all()
    assert (_late_duck(4.0) < 0.12).all()


def test_the_wide_hold_hooks_steeply_on_the_ridge_also_with_the_fist_jittered():
    """The eighth round's design: every straight pull (3 arms, and 3 more with Table I's +-1 cm
    fist jitter) hooks the fist, the load rising from 1 to 10 N within 3.5 cm of travel (2.3-3.1
    cm measured over 30 pulls; 0.2 s of foresight sees 2 cm), inside the strain bounds."""
    arms, env = _ridge_arms(), _ridge_design(WIDE_HOLD_GARMENT)
    rows = straight_pulls("catch", arms, env=env) + straight_pulls(
        "catch", arms, env=env, jitter=0.01, seed=1
    )
    for row in rows:
        assert row["as_in_the_paper"] and not row["sim_error"], row
        assert 0 < row["rise_1_to_10N_cm"] < 3.5, row
        assert row["strain_p99_up_to_stop"] < 0.03 and row["strain_max_up_to_stop"] < 0.10


def test_ducking_before_the_hook_passes_the_wide_holds_fist():
    """8 cm straight down from the start, then +X: the opening passes under the fist with the
    arm in the sleeve and the trial ends 20+ cm past the fist's X (a straight pull stops within
    3.5 cm of it, above), where the held arc meets the upper arm (a gripper collision: 3 of 3,
    one with a 10 N stop on the same step). A 45-degree duck of 4 cm from the first
    1 N of a straight pull does not free this hook (the stop 6.8-7.4 cm past the fist's X;
    docs/catch_design.md)."""
    env, arms = _ridge_catch(WIDE_HOLD_GARMENT)
    td = env.reset()
    fist_x = torch.tensor([a.fist_center[0] for a in arms])
    down = torch.tensor([0.0, 0.0, -0.1, 0.0]).expand(len(arms), -1)
    forward = torch.tensor([0.1, 0.0, 0.0, 0.0]).expand(len(arms), -1)
    done = torch.zeros(len(arms), dtype=torch.bool)
    end = {k: torch.zeros(len(arms)) for k in ("x", "inside", "stop", "collision")}
    for t in range(1500):
        td[keys.ACTION] = down if t < 80 else forward
        nxt = env.step(td)["next"]
        now = {
            "x": nxt[keys.MEASUREMENT][:, 0] - fist_x,
            "inside": nxt[keys.ARM_IN_SLEEVE][:, 0].float(),
            "stop": nxt[keys.SAFETY_STOP][:, 0].float(),
            "collision": nxt[GRIPPER_COLLISION][:, 0].float(),
        }
        end = {k: torch.where(done, end[k], now[k]) for k in end}
        done |= nxt["done"][:, 0]
        if done.all():
            break
        td = nxt
    assert done.all() and (end["stop"] + end["collision"] >= 1).all()
    assert (end["x"] > 0.2).all() and (end["inside"] == 1).all()
