"""The horizon effect's measurements: closed-loop states, forecast and true candidate forces."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import yaml

from hmpc import keys
from hmpc.cli import main
from hmpc.envs import DressingConfig
from hmpc.eval.horizon_spread import FORCE_TERMS, capture_states, spread_at, summarize
from hmpc.modules import ForceMapEstimator, HapticModel, MeasurementPredictor
from hmpc.mpc.controllers import ControllerFactory, ControllerSpec
from hmpc.runtime.participants import load_participants

ROOT = Path(__file__).parents[1]


def test_states_are_the_drivers_decisions_past_each_threshold_scored_on_both_paths():
    torch.manual_seed(0)
    make = ControllerFactory(
        ROOT / "recipes" / "mpc.yaml",
        HapticModel(ForceMapEstimator(), MeasurementPredictor()).eval(),
    )
    config = DressingConfig(scenario="full_arm")
    arms = load_participants(ROOT / "recipes" / "participants.yaml", "validation")[:2]
    offsets = (-0.17, -0.15)  # the start is ~0.2 m in front of the fist's centre
    driver = make(ControllerSpec("mpc", 2))
    captured = capture_states(config, arms, driver, "fist", offsets, max_steps=70)
    assert captured.arm == [0, 0, 1, 1]
    assert captured.criterion == ["x -0.17 m", "x -0.15 m"] * 2
    x = captured.views[keys.MEASUREMENT][:, 0]
    fist_x = torch.tensor([arms[a].fist_center[0] for a in captured.arm])
    assert (x >= fist_x + torch.tensor(offsets * 2)).all()
    assert all(step % 20 == 0 and step > 0 for step in captured.step)  # decisions only
    spread = spread_at(captured, make, config, horizon_steps=2)
    # The forecast is the driver's own planner, from the state it planned from.
    torch.testing.assert_close(spread["cost"]["forecast"], captured.driver_costs)
    # Far from the arm, J is its force term and the progress and yaw terms (no clearance or
    # stop-avoidance cost), for the forecast and for the oracle's clones alike.
    for side in ("forecast", "true"):
        total = spread["force_term"][side] + spread["progress_and_yaw"]
        torch.testing.assert_close(total, spread["cost"][side])
        assert torch.equal(spread["pick"][side], spread["cost"][side].argmin(-1))
    assert set(spread["force_term"]) == set(FORCE_TERMS)
    assert spread["force_term"]["true"].shape == (4, 28) and not spread["failed"].any()
    summary = summarize(spread, driver.planner.names, driver.planner.candidates[:, :3])
    assert summary["states"] == 4 and 0 <= summary["same_pick"] <= 1
    assert summary["force_term_spread"]["true"]["max_min"] >= 0


def test_the_command_writes_its_report_and_keeps_off_the_evaluation_arms(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(ROOT)
    recipe = yaml.safe_load((ROOT / "recipes" / "horizon_spread.yaml").read_text())
    region = {"scenario": "full_arm", "joint": "fist", "driver_horizon_steps": 1}
    recipe.update(
        count=1,
        horizons=[1],
        max_steps=50,
        out_dir=str(tmp_path),
        regions={"start": {**region, "offsets": [-0.17], "forces": []}},
    )
    path = tmp_path / "recipe.yaml"
    path.write_text(yaml.safe_dump(recipe))
    assert main(["horizon-spread", str(path)]) == 0
    assert "**start** (full_arm, driven by the MPC 0.01 s" in capsys.readouterr().out
    report = json.loads((tmp_path / "horizon_spread.json").read_text())
    assert report["regions"]["start"]["horizons"]["1"]["states"] == 1
    assert len(report["states"][0]["horizons"]["1"]["force_term"]["true"]) == 28
    assert (tmp_path / "horizon_spread.png").is_file()
    assert (tmp_path / "horizon_spread.md").is_file()
    assert main(["horizon-spread", str(path), "--set", "list=evaluation"]) == 2
    assert "evaluation participants are held out" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("horizons=[0]", "horizons must be ints >= 1"),
        ("regions.fist.joint=wrist", "joint one of ('fist', 'elbow')"),
        ("regions.fist.driver_horizon_steps=0", "driver_horizon_steps: an int >= 1"),
    ],
)
def test_recipe_mistakes_are_named(monkeypatch, capsys, override, message):
    monkeypatch.chdir(ROOT)
    assert main(["horizon-spread", "--set", override]) == 2
    assert message in capsys.readouterr().err
