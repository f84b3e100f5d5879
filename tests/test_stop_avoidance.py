"""Stop avoidance ranks last the held actions whose forecast |F| trips the 10 N safety stop."""

import pytest
import torch
from mpc_fakes import KinematicModel, measurement_at, recipe

from hmpc import keys
from hmpc.mpc.candidates import CandidateSet
from hmpc.mpc.policy import HapticMPCController
from hmpc.mpc.stop_avoidance import StopAvoidance

WALL_X, STIFFNESS = 0.0, 1000.0  # N/m: the sleeve goes taut once the gripper passes WALL_X
AVOID = {"weight": 1e4, "margin": 0.0}


class TautSleeveModel(KinematicModel):
    """Forecasts a pull back on the gripper, ``STIFFNESS`` N/m past ``WALL_X``, that never
    reaches the arm's force map: J alone sees nothing ahead, the safety monitor would."""

    def forecast(self, measurement, state, actions, horizon_steps):
        out = super().forecast(measurement, state, actions, horizon_steps)
        out.measurements[..., 7] = -STIFFNESS * (out.measurements[..., 0] - WALL_X).clamp_min(0)
        return out


def _choice(avoidance: dict | None, x: float) -> tuple[str, float]:
    """The chosen candidate's direction and the force the model forecasts at its hold's end."""
    settings = {**recipe(), "clearance": None, "stop_avoidance": avoidance}
    controller = HapticMPCController.from_recipe(settings, model=TautSleeveModel())
    controller.step(measurement_at((x, 0.0, 0.1))[0])
    index = controller.last["next", keys.CANDIDATE_INDEX].item()
    candidates = CandidateSet.from_config(settings["candidates"])
    travel = float(candidates.actions[index][0]) * settings["horizon_steps"] * keys.CONTROL_DT
    return candidates.names[index].split("/")[0], STIFFNESS * max(0.0, x + travel - WALL_X)


def test_cost_is_zero_under_the_limit_and_grows_with_the_forecast_peak():
    avoid = StopAvoidance(max_force=10.0, weight=1e4)
    forecast = torch.zeros(2, 3, 5, keys.MEAS_DIM)
    forecast[0, 1, 2, 7:10] = torch.tensor([6.0, 0.0, 8.0])  # |F| = 10 N: at the limit
    forecast[0, 2, 2, 7:10] = torch.tensor([0.0, -12.0, 0.0])  # 12 N mid-hold, then back
    forecast[1, 0, :, 9] = torch.linspace(0.0, 11.0, 5)  # rising to 11 N at the end
    cost = avoid(forecast)
    assert cost.flatten().tolist() == pytest.approx([0.0, 0.0, 2e4, 1e4, 0.0, 0.0], abs=1e-2)


def test_the_learned_controller_stops_short_of_the_stop_only_with_it():
    # 5 mm before the taut point: forward (2 cm in 0.2 s) is forecast at 15 N.
    name, force = _choice(None, -0.005)
    assert name == "forward" and force == pytest.approx(15.0)
    name, force = _choice(AVOID, -0.005)
    assert name != "forward" and force < 10.0
    # Far from it, the constraint changes nothing.
    assert _choice(AVOID, -0.1)[0] == _choice(None, -0.1)[0] == "forward"


def test_a_margin_stops_the_controller_that_much_short_of_the_limit():
    # 13 mm before the taut point forward is forecast at 7 N: under the limit, over 10 - 4.
    name, force = _choice(AVOID, -0.013)
    assert name == "forward" and force == pytest.approx(7.0)
    name, force = _choice({**AVOID, "margin": 4.0}, -0.013)
    assert name != "forward" and force < 6.0


def test_bad_settings_and_shapes_name_the_problem():
    with pytest.raises(ValueError, match="needs exactly"):
        StopAvoidance.from_config({"weight": 1.0}, max_force=10.0)
    with pytest.raises(ValueError, match="needs exactly"):
        StopAvoidance.from_config({**AVOID, "limit": 9.0}, max_force=10.0)
    with pytest.raises(ValueError, match="weight must be > 0"):
        StopAvoidance.from_config({**AVOID, "weight": 0.0}, max_force=10.0)
    with pytest.raises(ValueError, match="margin must be in"):
        StopAvoidance.from_config({**AVOID, "margin": 10.0}, max_force=10.0)
    with pytest.raises(ValueError, match="max_force must be > 0"):
        StopAvoidance(max_force=float("inf"), weight=1.0)
    assert StopAvoidance.from_config(None, max_force=10.0) is None
    with pytest.raises(ValueError, match="must have shape"):
        StopAvoidance(10.0, 1.0)(torch.zeros(3, 13))
