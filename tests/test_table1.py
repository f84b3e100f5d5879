"""Table I: recipe checks, chunks and resumption, the report's table and targets, end to end."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from hmpc.cli import main
from hmpc.config import UserError, load_recipe
from hmpc.envs import DressingConfig, DressingEnv
from hmpc.envs.dressing.scenarios import get_scenario
from hmpc.eval import table1
from hmpc.eval.table1 import chunk_layout, run_table1
from hmpc.eval.table1_report import check_targets, format_markdown, summarize
from hmpc.runtime.participants import load_participants

ROOT = Path(__file__).parents[1]


@pytest.fixture(autouse=True)
def _in_repo(monkeypatch):
    monkeypatch.chdir(ROOT)


def _recipe(tmp_path: Path, **overrides) -> dict:
    return load_recipe(
        "recipes/table1.yaml",
        {"out_dir": str(tmp_path), "progress": False, "workers": 1, "render": None, **overrides},
    )


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("rows.mpc", [0], "horizon"),
        ("rows.mpc", ["5"], "horizon"),
        ("rows.oracle", [20, 20], "twice"),
        ("rows.lqr", [1], "lqr"),
        ("trials", 0, "trials"),
        ("scenarios", ["random"], "scenarios"),
        ("pose_jitter", 0.2, "pose_jitter"),
        ("env.pose_jitter", 0.01, "env.pose_jitter"),
        ("participants.count", 11, "count"),
        ("row_sets.hmpc", {"mpc": "recipes/mpc.yaml", "rows": {"mpc": [1]}}, "other than"),
        ("row_sets.paper.rows", {"lqr": [1]}, r"row_sets\.paper\.rows: unknown row kind"),
        ("row_sets.paper", {"rows": {"mpc": [1]}}, "needs exactly"),
        ("row_sets.paper.mpc", "recipes/missing.yaml", "missing.yaml"),
    ],
)
def test_recipe_mistakes_are_user_errors(tmp_path, key, value, message):
    recipe = _recipe(tmp_path)
    *parents, leaf = key.split(".")
    node = recipe
    for part in parents:
        node = node[part]
    node[leaf] = value  # new keys too (--set only sets existing ones)
    with pytest.raises(UserError, match=message):
        run_table1(recipe)


def test_unknown_key_exits_2_naming_it(capsys):
    assert main(["table1", "--set", "horizon=5"]) == 2
    assert "horizon" in capsys.readouterr().err
    with pytest.raises(UserError, match="typo"):
        run_table1({**load_recipe("recipes/table1.yaml"), "typo": 1})


@pytest.mark.parametrize(("rows", "slots", "batch"), [(7, 80, 48), (3, 4, 6), (5, 3, 2), (1, 1, 9)])
def test_chunks_cover_every_cell_once_within_the_batch(rows, slots, batch):
    cells = []
    for row_ids, slot_ids in chunk_layout(rows, slots, batch):
        assert 1 <= len(row_ids) * len(slot_ids) <= batch
        cells += [(r, s) for r in row_ids for s in slot_ids]
    assert sorted(cells) == [(r, s) for r in range(rows) for s in range(slots)]


def _trials(
    scenario: str, controller: str, kind: str, h: float | None, wins: list[int], row_set="hmpc"
):
    """Two trials per participant; participant p succeeds in ``wins[p]`` of them."""
    return [
        {
            "scenario": scenario,
            "controller": controller,
            "kind": kind,
            "row_set": row_set,
            "horizon_s": h,
            "participant": p,
            "trial": t,
            "success": t < w,
            "peak_force_N": 2.0 + p + t,
            "safety_stop": t >= w,
            "sim_error": False,
            "gripper_collision": False,
            "out_of_reach": False,
            "timed_out": False,
            "duration_s": 5.0,
        }
        for p, w in enumerate(wins)
        for t in range(2)
    ]


def test_table_and_targets_from_synthetic_rows():
    trials = (
        _trials("full_arm", "MPC 0.01 s", "mpc", 0.01, [0, 0, 0, 0, 1])  # 10 %
        + _trials("full_arm", "MPC 0.20 s", "mpc", 0.2, [2, 2, 2, 2, 1])  # 90 %
        + _trials("full_arm", "oracle 0.20 s", "oracle", 0.2, [2, 2, 2, 2, 2])
        + _trials("full_arm", "oracle 0.01 s", "oracle", 0.01, [0, 0, 0, 0, 0])
        + _trials("catch", "MPC 0.20 s", "mpc", 0.2, [2, 2, 2, 2, 2])
        + _trials("catch", "straight line", "straight_line", None, [0, 0, 0, 0, 0])
        + _trials("full_arm", "MPC 0.20 s (paper)", "mpc", 0.2, [2, 2, 2, 2, 2], "paper")
        + _trials("full_arm", "oracle 0.20 s (paper)", "oracle", 0.2, [2, 2, 2, 2, 1], "paper")
    )
    summary = summarize(trials)
    row = summary[1]
    assert (row["trials"], row["participants"], row["success_rate"]) == (10, 5, 0.9)
    assert row["participant_success_min"] == 0.5 and row["participant_success_max"] == 1.0
    assert row["participant_success_std"] == pytest.approx(0.2)
    assert row["peak_force_max_N"] == 7.0 and row["safety_stops"] == 1
    assert row["paper_success"] == 0.9875 and summary[2]["paper_success"] is None

    targets = {t["target"]: t for t in check_targets(summary)}
    assert targets["full_arm: MPC 0.01 s success <= 10%"]["met"] is True
    assert targets["full_arm: MPC 0.20 s success >= 95%"]["met"] is False
    assert targets["catch: MPC 0.20 s success >= 95%"]["met"] is True
    assert targets["catch: MPC 0.01 s success <= 30%"]["met"] is None  # not run
    gap = targets["full_arm: MPC 0.20 s within 5 points of the oracle 0.20 s"]
    assert gap["value"] == pytest.approx(-0.1) and gap["met"] is False
    above = targets["full_arm: MPC 0.01 s within 5 points of the oracle 0.01 s"]
    assert above["value"] == pytest.approx(0.1) and above["met"] is False  # either side

    # A named row set's targets are its own: its learned rows against its oracle.
    paper = targets["full_arm: MPC 0.20 s (paper) within 5 points of the oracle 0.20 s (paper)"]
    assert paper["value"] == pytest.approx(0.1) and paper["met"] is False
    assert targets["full_arm: MPC 0.20 s (paper) success >= 95%"]["met"] is True
    assert targets["catch: MPC 0.20 s (paper) success >= 95%"]["met"] is None

    additions = {"hmpc": ["clearance constraint (3 cm)"], "paper": []}
    md = format_markdown(summary, check_targets(summary), ["header line"], additions)
    assert "| full_arm | hmpc | MPC 0.01 s | 10.0 % | 1.25 % | 0.0 %–50.0 % (20.0 %) |" in md
    assert "| catch | hmpc | straight line | 0.0 % | – |" in md
    assert "| full_arm | paper | MPC 0.20 s (paper) | 100.0 % | 98.75 % |" in md
    assert "- row set `paper`, additions to the paper's J and monitor: none" in md
    assert "- row set `hmpc`, additions to the paper's J and monitor: clearance" in md
    assert "- full_arm: MPC 0.20 s success >= 95%: 90.0 %: NOT met" in md
    assert "- catch: MPC 0.01 s success <= 30%: not measured (row not run)" in md
    assert "within 5 points of the oracle 0.20 s: -10.0 points: NOT met" in md


def test_pose_jitter_moves_the_listed_fist_and_keeps_the_start():
    arms = load_participants("recipes/participants.yaml", "evaluation")[:2]
    env = DressingEnv(DressingConfig(scenario="catch", pose_jitter=0.01), batch_size=2, seed=3)
    env.set_participants(arms)
    td = env.reset()
    for b, arm in enumerate(arms):
        moved = env.participants[b]
        offset = torch.tensor(moved.fist_center) - torch.tensor(arm.fist_center)
        assert 0 < offset.abs().max() <= 0.01
        assert {**moved.as_dict(), "fist_center": arm.fist_center} == arm.as_dict()
        start = get_scenario("catch").start_position(arm, float(env.rim_drop[b]), None)
        assert torch.allclose(td["measurement"][b, :3], start.float())


def test_tiny_table1_runs_resumes_and_refuses_stale_chunks(tmp_path, capsys, monkeypatch):
    overrides = {
        "participants.count": 1,
        "trials": 1,
        "max_steps": 30,
        "scenarios": ["catch"],
        "rows": {"mpc": [1, 20], "oracle": [1], "cem": [5], "mppi": [], "straight_line": True},
        "row_sets.paper.rows": {"mpc": [], "oracle": [20]},  # merged into the paper set
        "batch_size": 2,
    }
    straight = {"recipe": "recipes/render.yaml", "controller": "straight_line", "horizon_steps": 20}
    render = {**straight, "participant": 0}
    report = run_table1(_recipe(tmp_path, **overrides, render=render))
    pictures = {p.name for p in (tmp_path / "render").iterdir()}
    assert "catch_straight_line_p0.gif" in pictures
    assert any(name.startswith("catch_straight_line_p0_t") for name in pictures)  # key frames
    names = [r["controller"] for r in report["summary"]]
    assert names == [
        "MPC 0.01 s",
        "MPC 0.20 s",
        "oracle 0.01 s",
        "CEM 0.05 s",
        "straight line",
        "oracle 0.20 s (paper)",
    ]
    assert report["chunks"] == report["chunks_run"] == 3  # 6 rows, 2 envs at a time
    saved = json.loads((tmp_path / "results.json").read_text())
    assert len(saved["trials"]) == 6 and saved["wall_s"] > 0
    md = (tmp_path / "table1.md").read_text()
    assert "- row set `paper`, additions to the paper's J and monitor: none" in md
    assert {Path(p).name for p in saved["plots"]} == {
        "paths_catch.png",
        "force_catch.png",
        "paths_catch_paper.png",
        "force_catch_paper.png",
    }
    for t in saved["trials"]:
        assert 0 < t["duration_s"] <= 0.3 and t["participant"] == 0
        assert 0.0 <= t["peak_force_N"] < 20.0 and max(map(abs, t["fist_offset_m"])) <= 0.01
    assert "| catch | hmpc | MPC 0.20 s |" in (tmp_path / "table1.md").read_text()
    for plot in saved["plots"]:
        assert Path(plot).stat().st_size > 10_000

    again = run_table1(_recipe(tmp_path, **overrides))  # every chunk is on disk: no work
    assert again["chunks_run"] == 0 and again["trials"] == report["trials"]
    with pytest.raises(UserError, match="another recipe"):
        run_table1(_recipe(tmp_path, **{**overrides, "max_steps": 31}))
    # The same recipe on a changed simulator (physics, garment or a scenario's start).
    monkeypatch.setattr(table1, "simulator_digest", lambda: "changed physics")
    with pytest.raises(UserError, match="or simulator"):
        run_table1(_recipe(tmp_path, **overrides))


@pytest.mark.slow  # two spawned workers import torch, torchrl and SAPIEN: ~30-50 s here
def test_two_workers_give_the_same_trials_as_one(tmp_path):
    overrides = {
        "participants.count": 1,
        "trials": 1,
        "max_steps": 25,
        "scenarios": ["catch"],
        "rows": {"mpc": [], "oracle": [], "cem": [5], "mppi": [], "straight_line": True},
        "row_sets": None,  # the hmpc rows only
        "batch_size": 1,
    }
    one = run_table1(_recipe(tmp_path / "one", **overrides))
    two = run_table1(_recipe(tmp_path / "two", **overrides, workers=2))
    assert two["chunks_run"] == 2 and two["trials"] == one["trials"]  # each chunk seeded alone


def test_a_table_of_one_row_set_only_runs_it_and_an_empty_table_is_refused(tmp_path):
    recipe = _recipe(tmp_path, rows={"mpc": [], "oracle": [], "cem": [], "mppi": []})
    recipe["rows"]["straight_line"] = False
    assert [r.name for r in table1.all_rows(recipe)][:2] == [
        "MPC 0.01 s (paper)",
        "MPC 0.05 s (paper)",
    ]
    recipe["row_sets"] = None
    with pytest.raises(UserError, match="name no controller"):
        run_table1(recipe)
