"""The clearance constraint keeps the gripper off the arm, whatever the model prefers."""

import pytest
import torch
from mpc_fakes import KinematicModel, measurement_at, recipe

from hmpc import keys
from hmpc.envs import DressingConfig
from hmpc.envs.dressing.env import GRIPPER_CLEARANCE
from hmpc.keys import GRIPPER_COLLISION
from hmpc.mpc.candidates import CandidateSet
from hmpc.mpc.clearance import ClearanceConstraint
from hmpc.mpc.policy import HapticMPCController, HapticMPCPolicy
from hmpc.runtime.rollout import make_env, run_episodes

UP = torch.tensor([[0.0, 0.0, 1.0]])


class DescendingModel(KinematicModel):
    """Predicts a force that grows with the gripper's height (``gain`` N/m above z = 0): every
    step down looks cheaper, the way a slack sleeve does when a rigid gripper drives onto the
    arm."""

    def __init__(self, gain: float = 100.0) -> None:
        super().__init__()
        self.gain = gain

    def force_at(self, measurement: torch.Tensor) -> torch.Tensor:
        force = torch.zeros(*measurement.shape[:-1], keys.N_TAXELS)
        force[..., 0] = self.gain * measurement[..., 2].clamp_min(0.0)
        return force


def _controller(clearance: dict | None) -> HapticMPCController:
    settings = {**recipe(), "clearance": clearance}
    return HapticMPCController.from_recipe(settings, model=DescendingModel())


def _choice(controller: HapticMPCController) -> str:
    names = CandidateSet.from_config(recipe()["candidates"]).names
    return names[controller.last["next", keys.CANDIDATE_INDEX].item()].split("/")[0]


def test_cost_is_zero_while_clear_and_grows_with_the_shortfall():
    c = ClearanceConstraint(min_distance=0.03, weight=1e5, hold_steps=20)
    actions = torch.tensor(
        [[[0.1, 0, 0, 0], [0, 0, -0.05, 0], [0, 0, -0.1, 0], [0, 0, 0.1, 0], [0, 0.1, 0, 0]]]
    )
    cost = c(torch.tensor([[0.04]]), UP, actions)[0]
    # 4 cm above: forward, sideways and up stay clear; 1 cm (0.05 m/s for 0.2 s) down leaves
    # 3 cm; 2 cm down leaves 2 cm, 1 cm short.
    assert cost.tolist() == pytest.approx([0.0, 0.0, 1000.0, 0.0, 0.0], abs=1e-3)
    # Already too close: every action that does not move away is short, the fastest away least.
    cost = c(torch.tensor([[0.025]]), UP, actions)[0]
    assert cost.argmin().item() == 3 and (cost[[0, 1, 2, 4]] > 0).all()


def test_a_clear_candidate_beats_any_cost_j_can_give():
    low = _controller(None)
    low.step(measurement_at((0.0, 0.0, 0.1))[0])
    assert _choice(low) == "forward_down"  # the model's preference, unconstrained
    # 2.2 cm: too close already; forward_up climbs back to 3.6 cm and still makes progress.
    for clearance, expected in ((0.2, "forward_down"), (0.035, "forward"), (0.022, "forward_up")):
        controller = _controller({"min_distance": 0.03, "weight": 1e5})
        x = measurement_at((0.0, 0.0, 0.1))[0]
        controller.step(x, arm_clearance=torch.tensor([clearance]), arm_normal=UP[0])
        assert _choice(controller) == expected, clearance


class SnagUnlessDownModel(KinematicModel):
    """Forecasts a 15 N pull on the gripper for every held action except those that go down,
    toward the arm: the state of a sleeve hooked on the fist above the forearm."""

    def forecast(self, measurement, state, actions, horizon_steps):
        out = super().forecast(measurement, state, actions, horizon_steps)
        down = (actions[..., 2] < 0).unsqueeze(-1)  # (B, K, 1)
        out.measurements[..., 7] = torch.where(down, 0.0, -15.0)
        return out


def test_the_recipe_ranks_a_collision_below_a_forecast_stop():
    """A 10 N stop is the safe failure, the gripper on the arm is not: with the recipe's weights
    a candidate that stays clear wins even when it is forecast over the stop's limit and one
    that dives toward the skin is forecast slack."""
    settings = recipe()
    assert settings["clearance"] is not None and settings["stop_avoidance"] is not None
    controller = HapticMPCController.from_recipe(settings, model=SnagUnlessDownModel())
    # 3.5 cm above the forearm: forward_down (1.4 cm down in the hold) ends 0.9 cm too close.
    x = measurement_at((0.0, 0.0, 0.1))[0]
    controller.step(x, arm_clearance=torch.tensor([0.035]), arm_normal=UP[0])
    assert not _choice(controller).endswith("down")
    # The weights of the recipe before this ordering: the dive toward the skin won.
    settings["clearance"]["weight"] = 1e5
    controller = HapticMPCController.from_recipe(settings, model=SnagUnlessDownModel())
    controller.step(x, arm_clearance=torch.tensor([0.035]), arm_normal=UP[0])
    assert _choice(controller).endswith("down")


def test_bad_settings_and_missing_arm_entries_name_the_problem():
    with pytest.raises(ValueError, match="needs exactly"):
        ClearanceConstraint.from_config({"min_distance": 0.03})
    with pytest.raises(ValueError, match="min_distance must be > 0"):
        ClearanceConstraint.from_config({"min_distance": -0.01, "weight": 1.0})
    c = ClearanceConstraint(0.03, 1e5)
    with pytest.raises(ValueError, match="NaN or inf"):
        c(torch.tensor([[float("nan")]]), UP, torch.zeros(1, 2, 4))
    with pytest.raises(ValueError, match="must have shapes"):
        c(torch.tensor([0.1]), UP, torch.zeros(1, 2, 4))
    controller = _controller({"min_distance": 0.03, "weight": 1e5})
    with pytest.raises(ValueError, match="arm_clearance"):
        controller.step(torch.zeros(13))


def test_in_the_simulator_a_descending_controller_collides_without_it_and_never_with_it():
    """Closed loop on the dressing env: the model prefers going down onto the arm (a 2 cm step
    down saves more of J than a step forward earns, down to ~1 cm above the fist's centre)."""
    outcomes = {}
    for name, clearance in (("off", None), ("on", {"min_distance": 0.03, "weight": 1e5})):
        policy = HapticMPCPolicy.from_recipe(
            {**recipe(), "clearance": clearance}, model=DescendingModel(gain=1000.0)
        )
        env = make_env(DressingConfig(scenario="full_arm"), policy, batch_size=1, seed=0)
        rollout = run_episodes(env, policy, max_steps=300)
        outcomes[name] = rollout
    off, on = outcomes["off"], outcomes["on"]
    assert off["next", GRIPPER_COLLISION].any()
    assert not on["next", GRIPPER_COLLISION].any()
    clearance = on["next", keys.ARM_CLEARANCE][0, :, 0]
    assert clearance.min() > GRIPPER_CLEARANCE
    # It still went down as far as the constraint allowed, i.e. it followed the model.
    assert clearance[-1] < clearance[0] and clearance.min() < 0.04
