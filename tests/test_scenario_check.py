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


def test_an_unknown_scenario_or_count_is_a_user_error(tmp_path):
    out = ["--out", str(tmp_path / "x")]
    assert main(["check-scenarios", LISTS, "--scenarios", "hover", *out]) == 2
    assert main(["check-scenarios", LISTS, "--count", "0", *out]) == 2
