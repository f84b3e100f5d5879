"""The main job runs end to end on the shipped checkpoint (a short version of `make demo`)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from hmpc.eval.demo import run_demo

ROOT = Path(__file__).parents[1]


def test_demo_runs_on_the_shipped_checkpoint(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    recipe = yaml.safe_load((ROOT / "recipes" / "demo.yaml").read_text())
    recipe.update(
        trials=1,
        max_steps=60,
        scenarios=["catch"],
        oracle=True,
        out_dir=str(tmp_path),
        progress=False,
    )
    report = run_demo(recipe)
    rows = report["scenarios"]["catch"]
    assert [r["controller"] for r in rows] == [
        "MPC 0.01 s",
        "MPC 0.05 s",
        "MPC 0.20 s",
        "oracle 0.20 s",
        "straight line",
    ]
    assert all(0.0 <= r["peak_force_N"] < 20.0 for r in rows)
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["scenarios"]["catch"] == rows
    for plot in saved["plots"]:
        assert Path(plot).stat().st_size > 10_000


def test_demo_rejects_unknown_keys(tmp_path):
    with pytest.raises(ValueError, match="horizon"):
        run_demo({"horizon": [1], "out_dir": str(tmp_path)})
