"""`hmpc sweep`: the wandb sweep file's grid as offline wandb runs, read back from their files."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from wandb_offline import read_run

from hmpc.config import UserError
from hmpc.eval.sweep import grid, load_sweep, run_sweep

ROOT = Path(__file__).parents[1]


@pytest.fixture(autouse=True)
def _in_repo(monkeypatch):
    monkeypatch.chdir(ROOT)
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")


def test_the_shipped_file_is_a_wandb_grid_over_horizons_and_scenarios():
    raw = yaml.safe_load((ROOT / "recipes" / "sweep_horizons.yaml").read_text())
    assert raw["method"] == "grid" and raw["parameters"]["horizon_steps"] == {"values": [1, 5, 20]}
    points = grid(load_sweep("recipes/sweep_horizons.yaml"))
    assert {(p["horizon_steps"], p["scenario"]) for p in points} == {
        (h, s) for h in (1, 5, 20) for s in ("full_arm", "catch")
    }


def test_sweep_file_mistakes(tmp_path):
    path = tmp_path / "bad.yaml"
    good = yaml.safe_load((ROOT / "recipes" / "sweep_horizons.yaml").read_text())
    for change, message in (
        ({"method": "bayes"}, "grid"),
        ({"hmpc": 1}, "not wandb sweep keys"),
        ({"parameters": {"recipe": {"value": "recipes/table1.yaml"}, "trials": 3}}, "trials"),
    ):
        path.write_text(yaml.safe_dump({**good, **change}))
        with pytest.raises(UserError, match=message):
            load_sweep(path)
    typo = {**good, "parameters": {**good["parameters"], "trails": {"value": 1}}}
    path.write_text(yaml.safe_dump(typo))
    with pytest.raises(UserError, match="trails"):  # before any simulation
        run_sweep(path)


def test_agent_needs_a_wandb_server():
    with pytest.raises(UserError, match="WANDB_MODE=offline"):
        run_sweep("recipes/sweep_horizons.yaml", agent=True)


def test_each_grid_point_is_an_offline_run_with_config_and_summary(tmp_path):
    overrides = {
        "parameters.horizon_steps.values": [1, 20],
        "parameters.scenario.values": ["catch"],
        "parameters.trials.value": 1,
        "parameters.out_dir.value": str(tmp_path),
        "parameters.recipe.value": "recipes/demo.yaml",
    }
    sweep = load_sweep("recipes/sweep_horizons.yaml", overrides)
    sweep_file = tmp_path / "sweep.yaml"
    sweep["parameters"].update(
        {
            "participants.count": {"value": 1},
            "max_steps": {"value": 20},
            "progress": {"value": False},
        }
    )
    sweep_file.write_text(yaml.safe_dump(sweep))
    reports = run_sweep(sweep_file)
    assert [r["summary"][0]["controller"] for r in reports] == ["MPC 0.01 s", "MPC 0.20 s"]
    runs = sorted((tmp_path / "wandb").glob("offline-run-*"))
    assert len(runs) == 2
    seen = set()
    for run_dir in runs:
        run = read_run(run_dir)
        assert run["group"] == "table1-horizons"
        h, scenario = run["config"]["horizon_steps"], run["config"]["scenario"]
        assert run["name"] == f"horizon_steps={h}-scenario={scenario}"
        assert run["config"]["table1"]["rows"]["mpc"] == [h]
        assert 0.0 <= run["summary"]["success_rate"] <= 1.0
        assert run["summary"]["peak_force_max_N"] >= run["summary"]["peak_force_mean_N"] >= 0.0
        assert (run_dir / "files" / "media" / "table").is_dir()
        seen.add((h, scenario))
    assert seen == {(1, "catch"), (20, "catch")}


def test_a_design_sweep_runs_check_scenarios_per_point_and_tables_them(tmp_path):
    """A sweep whose base recipe is check-scenarios': each point's `env.` keys override the
    simulator, its report and offline run carry the shares, and summary.md tables them."""
    overrides = {
        "parameters.out.value": str(tmp_path / "design.json"),
        "parameters.oracle.value": False,
        "parameters.jitter_repeats.value": 0,
    }
    sweep = load_sweep("recipes/sweep_catch_design.yaml", overrides)
    # Parameter names with dots are set on the mapping (a dotted --set would split them).
    sweep["parameters"]["env.garment.grasp_pad_stiffness"] = {"values": [0, 1000]}
    sweep["parameters"]["count"] = {"value": 1}
    sweep_file = tmp_path / "sweep.yaml"
    sweep_file.write_text(yaml.safe_dump(sweep))
    reports = run_sweep(sweep_file)
    assert [r["env"]["garment"]["grasp_pad_stiffness"] for r in reports] == [0, 1000]
    assert all(r["env"]["start_offset"] == [0, 0, -0.03] for r in reports)
    assert all(len(r["catch"]["rows"]) == 1 for r in reports)
    names = [
        "env.garment.grasp_half_width=5-env.garment.grasp_pad_stiffness=" + k for k in ("0", "1000")
    ]
    assert sorted(p.stem for p in (tmp_path / "design").glob("*.json")) == names
    runs = sorted((tmp_path / "design" / "wandb").glob("offline-run-*"))
    assert len(runs) == 2
    for run_dir in runs:
        run = read_run(run_dir)
        assert run["group"] == "catch-design"
        assert 0.0 <= run["summary"]["catch/hooked_on_the_fist"] <= 1.0
    table = (tmp_path / "design" / "summary.md").read_text().splitlines()
    assert len(table) == 4 and "catch/hooked_on_the_fist" in table[0]
    assert table[2].startswith(f"| {names[0]} |")


def test_a_design_sweep_names_a_key_that_is_neither_recipe_nor_env(tmp_path):
    sweep = load_sweep("recipes/sweep_catch_design.yaml")
    sweep["parameters"]["garment.friction"] = {"value": 0.5}  # env. forgotten
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(sweep))
    with pytest.raises(UserError, match="garment.friction"):
        run_sweep(path)
