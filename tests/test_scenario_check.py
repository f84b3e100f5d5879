"""The scenario check: fixed participant lists, and the straight pull's report rows."""

from __future__ import annotations

import pytest

from hmpc.cli import main
from hmpc.envs.dressing.anthropometry import ANTHROPOMETRY_RANGES
from hmpc.eval.scenario_check import straight_pulls
from hmpc.runtime.participants import load_participants

LISTS = "recipes/participants.yaml"


def test_the_participant_lists_span_the_ranges_and_do_not_overlap():
    evaluation = load_participants(LISTS, "evaluation")
    validation = load_participants(LISTS, "validation")
    assert len(evaluation) == len(validation) == 10
    assert not set(evaluation) & set(validation)
    for name, (lo, hi) in ANTHROPOMETRY_RANGES.items():
        values = sorted(getattr(p, name) for p in evaluation)
        # A Latin hypercube: one participant in each tenth of every range.
        strata = [int((v - lo) / (hi - lo) * 10) for v in values]
        assert strata == list(range(10)), name


def test_an_unknown_list_is_named(tmp_path):
    assert main(["check-scenarios", LISTS, "--list", "training", "--out", str(tmp_path / "x")]) == 2


def test_a_straight_pull_reports_every_participant():
    arms = load_participants(LISTS, "evaluation")[:2]
    rows = straight_pulls("catch", arms, max_steps=5)
    assert [r["participant"] for r in rows] == [0, 1]
    assert not any(r["stopped_at_10N"] for r in rows)  # 5 steps: far from any catch
    assert all(r["past_fist_x"] < 0 for r in rows)


def test_set_participants_needs_one_per_env():
    from hmpc.envs import DressingEnv

    env = DressingEnv(batch_size=2)
    with pytest.raises(ValueError, match="one participant per env"):
        env.set_participants(load_participants(LISTS, "evaluation")[:1])


def test_the_oracle_check_reports_each_horizon_and_participant():
    from hmpc.eval.scenario_check import oracle_trials

    arms = load_participants(LISTS, "validation")[:2]
    report = oracle_trials("catch", arms, [1, 5], max_steps=3, progress=False)
    assert list(report) == ["0.01 s", "0.05 s"]
    for row in report.values():
        assert [p["participant"] for p in row["per_participant"]] == [0, 1]
        assert row["success"] == 0.0  # 3 steps reach no elbow
        for p in row["per_participant"]:  # and nothing else ended them
            assert not (p["sim_error"] or p["gripper_collision"] or p["out_of_reach"])
            # Which way it went from its start: 3 steps at <= 0.1 m/s and 0.02 rad per step.
            assert -0.1 <= p["lowest_dz_cm"] <= 0 <= p["highest_dz_cm"] <= 0.1
            assert 0 <= p["widest_dy_cm"] <= 0.1 and 0 <= p["widest_yaw_rad"] <= 0.07


def test_an_unknown_scenario_or_count_is_a_user_error(tmp_path):
    out = ["--out", str(tmp_path / "x")]
    assert main(["check-scenarios", LISTS, "--scenarios", "hover", *out]) == 2
    assert main(["check-scenarios", LISTS, "--count", "0", *out]) == 2


def test_a_simulator_override_reaches_the_pulls_and_a_bad_one_is_named(tmp_path):
    """``--set`` checks a candidate garment: the pulls run on it (a pinch with stiff pads hangs
    its opening lower, so the catch start moves up with it), and an unknown key is one line."""
    arms = load_participants(LISTS, "validation")[:1]
    bare = straight_pulls("catch", arms, max_steps=2)
    held = straight_pulls("catch", arms, max_steps=2, env={"garment": {"grasp_pad_stiffness": 300}})
    assert held[0]["gripper_z_at_start"] > bare[0]["gripper_z_at_start"] + 0.01
    from hmpc.eval.scenario_check import scenario_config

    config = scenario_config("catch", {"garment": {"grasp_pad_stiffness": 300.0}})
    assert config.garment.grasp_pad_stiffness == 300.0 and config.scenario == "catch"
    out = ["--out", str(tmp_path / "x"), "--count", "1"]
    assert main(["check-scenarios", LISTS, "--set", "garment.fricton=0.5", *out]) == 2
    assert main(["check-scenarios", LISTS, "--jitter-repeats", "-1", *out]) == 2


def test_jittered_pulls_move_each_fist_and_keep_its_start():
    arms = load_participants(LISTS, "validation")[:2]
    still = straight_pulls("catch", arms * 2, max_steps=2)
    moved = straight_pulls("catch", arms * 2, max_steps=2, jitter=0.01, seed=1)
    # The robot's start stays set for the listed arm; the fist moves, so past_fist_x changes.
    assert [r["gripper_x_at_stop"] for r in moved] == pytest.approx(
        [r["gripper_x_at_stop"] for r in still]
    )
    shifts = [m["past_fist_x"] - s["past_fist_x"] for m, s in zip(moved, still, strict=True)]
    assert all(0 < abs(d) <= 0.01 for d in shifts)
    # Each row names its fist's jitter: the same shift along X, none without jitter.
    assert [m["fist_jitter_cm"][0] for m in moved] == pytest.approx(
        [-100 * d for d in shifts], abs=0.011
    )
    assert all(r["fist_jitter_cm"] == [0.0, 0.0, 0.0] for r in still)
    assert all(max(map(abs, m["fist_jitter_cm"])) <= 1.0 for m in moved)


def test_a_participant_override_applies_to_every_listed_arm(tmp_path):
    """(Had the listed arm kept its bare fist beside the config's fingered one, the env would
    refuse it: an arm's capsule count is fixed per env.)"""
    import json

    out = tmp_path / "check.json"
    args = ["check-scenarios", LISTS, "--list", "validation", "--count", "1", "--out", str(out)]
    assert main([*args, "--scenarios", "catch", "--set", "participant.fingers=3"]) == 0
    report = json.loads(out.read_text())
    assert report["env"] == {"participant": {"fingers": 3}}
    assert main([*args, "--set", "participant.fingers=9"]) == 2
