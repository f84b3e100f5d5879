"""One controller factory: a spec (kind x horizon) and the MPC recipe give every command's
controller; the horizon given once reaches the planner."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from hmpc.cli import main
from hmpc.config import UserError
from hmpc.envs import DressingConfig, DressingEnv
from hmpc.eval.table1 import table_rows
from hmpc.modules import ForceMapEstimator, HapticModel, MeasurementPredictor
from hmpc.mpc.controllers import (
    CONTROLLER_KINDS,
    PLANNING_KINDS,
    ControllerFactory,
    ControllerSpec,
)
from hmpc.mpc.exploration import Exploration, ExploringOraclePolicy, ExploringPlanner
from hmpc.mpc.oracle import OraclePolicy
from hmpc.mpc.policy import HapticMPCPolicy, mpc_recipe
from hmpc.mpc.scripted import StraightLinePolicy

ROOT = Path(__file__).parents[1]
RECIPE = ROOT / "recipes" / "mpc.yaml"


@pytest.fixture(scope="module")
def model() -> HapticModel:
    torch.manual_seed(0)
    return HapticModel(ForceMapEstimator(), MeasurementPredictor()).eval()


@pytest.fixture(scope="module")
def sim() -> DressingEnv:
    return DressingEnv(DressingConfig(scenario="full_arm"), batch_size=2)


def _horizon(policy) -> int | None:
    """The horizon the policy's planner scores with (env steps)."""
    if isinstance(policy, HapticMPCPolicy):
        return policy.env.horizon_steps
    if isinstance(policy, OraclePolicy):
        return policy.planner.horizon
    return None


@pytest.mark.parametrize("kind", CONTROLLER_KINDS)
def test_every_kind_is_built_and_its_horizon_reaches_the_planner(kind, model, sim):
    make = ControllerFactory(RECIPE, model)
    policy = make(ControllerSpec(kind, 5), sim, slice(1, 2))
    planners = {"mpc": "FixedSetPlanner", "cem": "CEMPlanner", "mppi": "MPPIPlanner"}
    if kind in planners:
        assert isinstance(policy, HapticMPCPolicy) and policy.model is model
        assert type(policy.planner).__name__ == planners[kind]
    elif kind == "oracle":
        assert isinstance(policy, OraclePolicy) and policy.rows == slice(1, 2)
        assert policy.planner.batch_size == 1  # it plans for the rows it drives
    else:
        assert isinstance(policy, StraightLinePolicy)
    assert _horizon(policy) == (5 if kind in PLANNING_KINDS else None)
    assert policy.safety is not None  # every evaluated controller answers to the monitor
    # No horizon in the spec: the MPC recipe's, read in one place.
    default = make(ControllerSpec(kind), sim)
    assert _horizon(default) == (mpc_recipe(RECIPE)["horizon_steps"] if _horizon(policy) else None)


def test_a_table1_rows_section_gives_the_specs_and_their_horizons(model, sim):
    rows = table_rows({"mpc": [1, 20], "oracle": [5], "cem": [], "straight_line": True})
    assert rows == [
        ControllerSpec("mpc", 1),
        ControllerSpec("mpc", 20),
        ControllerSpec("oracle", 5),
        ControllerSpec("straight_line"),
    ]
    assert [r.name for r in rows] == ["MPC 0.01 s", "MPC 0.20 s", "oracle 0.05 s", "straight line"]
    make = ControllerFactory(RECIPE, model)
    assert [_horizon(make(r, sim)) for r in rows] == [1, 20, 5, None]


def test_unknown_kinds_and_bad_horizons_are_named():
    with pytest.raises(UserError, match="unknown controller kind 'straight'; expected one of"):
        ControllerSpec("straight")
    with pytest.raises(UserError, match="mpc: horizon_steps must be an int >= 1 or null, got 0"):
        ControllerSpec("mpc", 0)
    with pytest.raises(UserError, match="got 2.5"):
        ControllerSpec("oracle", 2.5)
    assert ControllerSpec("straight_line", 20) == ControllerSpec("straight_line")  # no horizon


def test_the_oracle_needs_the_simulator(model):
    with pytest.raises(ValueError, match="pass env"):
        ControllerFactory(RECIPE, model)(ControllerSpec("oracle", 5))


def test_exploring_factories_build_the_unguarded_collection_drivers(model, sim):
    make = ControllerFactory(RECIPE, model, Exploration(0.5, 0.01))
    driver = make(ControllerSpec("mpc", 5))
    assert isinstance(driver.planner, ExploringPlanner) and driver.safety is None
    assert driver.env.horizon_steps == 5
    oracle = make(ControllerSpec("oracle", 1), sim)
    assert isinstance(oracle, ExploringOraclePolicy) and oracle.safety is None
    assert oracle.planner.horizon == 1
    max_force = mpc_recipe(RECIPE)["safety"]["max_force"]
    assert oracle.planner.shadow.config.force_limit == max_force
    with pytest.raises(UserError, match="controller 'cem' does not explore"):
        make(ControllerSpec("cem", 5))


def test_render_names_an_unknown_controller(capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    assert main(["render", "--controller", "straight"]) == 2
    err = capsys.readouterr().err
    assert "unknown controller kind 'straight'" in err and "straight_line" in err
