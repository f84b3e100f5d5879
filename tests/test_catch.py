"""The catch scenario on validation arms: the straight pull hooks the fist, and ducking under it
in time dresses (issue 26's checks of the scenario, at the shipped physics)."""

from __future__ import annotations

import pytest
import torch

from hmpc import keys
from hmpc.envs import DressingConfig, DressingEnv
from hmpc.eval.scenario_check import straight_pulls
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
