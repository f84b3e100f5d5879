"""The main job (`make demo` = `hmpc demo`): a short Table I on the shipped checkpoint."""

from __future__ import annotations

import json
from pathlib import Path

from hmpc.cli import main
from hmpc.config import load_recipe
from hmpc.eval.table1 import participants_of, table_rows

ROOT = Path(__file__).parents[1]


def test_demo_is_a_short_table1_over_the_evaluation_participants(monkeypatch):
    monkeypatch.chdir(ROOT)
    demo = load_recipe("recipes/demo.yaml")
    assert len(participants_of(demo)) == 10 and demo["scenarios"] == ["full_arm", "catch"]
    assert [r.name for r in table_rows(demo["rows"])] == [
        "MPC 0.01 s",
        "MPC 0.05 s",
        "MPC 0.20 s",
        "straight line",
    ]
    full = load_recipe("recipes/table1.yaml")
    assert set(demo) == set(full)  # the same protocol, shorter
    assert demo["trials"] < full["trials"] and demo["max_steps"] <= full["max_steps"]


def test_demo_runs_on_the_shipped_checkpoint(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    argv = ["demo", "--set", f"out_dir={tmp_path}", "--set", "progress=false"]
    for setting in ("participants.count=1", "max_steps=60", "scenarios=[catch]"):
        argv += ["--set", setting]
    assert main(argv) == 0
    assert "| catch | hmpc | MPC 0.20 s |" in capsys.readouterr().out
    saved = json.loads((tmp_path / "results.json").read_text())
    assert [r["controller"] for r in saved["summary"]] == [
        "MPC 0.01 s",
        "MPC 0.05 s",
        "MPC 0.20 s",
        "straight line",
    ]
    assert all(0.0 <= t["peak_force_N"] < 20.0 for t in saved["trials"])
    assert (tmp_path / "table1.md").read_text().startswith("# Table I in simulation")
    for plot in saved["plots"]:
        assert Path(plot).stat().st_size > 10_000
