"""Algorithm 1: estimation every step, replanning every 20, the safety monitor always last."""

import pytest
import torch
from mpc_fakes import RECIPE_PATH, CatchModel, KinematicModel, measurement_at, recipe
from torchrl.modules.planners import MPCPlannerBase

from hmpc.config import UserError
from hmpc.keys import (
    CANDIDATE_COST,
    CANDIDATE_INDEX,
    ESTIMATED_FORCE_MAP,
    MEASUREMENT,
    SAFETY_STOP,
)
from hmpc.mpc.candidates import CandidateSet
from hmpc.mpc.cost import HapticCost
from hmpc.mpc.model_env import HapticModelEnv
from hmpc.mpc.planner import FixedSetPlanner
from hmpc.mpc.policy import HapticMPCController, HapticMPCPolicy, StepController
from hmpc.mpc.safety import SafetyMonitor, StopCause
from hmpc.mpc.scripted import StraightLinePolicy


def monitor() -> SafetyMonitor:
    return SafetyMonitor.from_config(recipe()["safety"])


def fixed_set_controller(model, batch_size: int = 1) -> HapticMPCController:
    # The fake measurements here have no arm: the clearance constraint has its own tests.
    settings = {**recipe(), "clearance": None}
    return HapticMPCController.from_recipe(settings, model=model, batch_size=batch_size)


class AdversarialPlanner(MPCPlannerBase):
    """Always full speed along +X, and tries to clear every flag it can reach."""

    def planning(self, tensordict):
        tensordict.set(SAFETY_STOP, torch.zeros(*tensordict.batch_size, 1, dtype=torch.bool))
        tensordict.get(MEASUREMENT).zero_()  # pretend the force went away
        return torch.tensor([0.25, 0.0, 0.0, 0.0]).expand(*tensordict.batch_size, 4)


# --- Algorithm 1 timing -------------------------------------------------------------------


def test_replans_exactly_every_20_steps_after_estimating():
    model = KinematicModel()
    controller = fixed_set_controller(model)
    for _ in range(61):
        controller.step(torch.zeros(13))
    assert controller.decisions == 4 and len(model.forecast_actions) == 4
    # The estimator had seen 1, 21, 41, 61 measurements when each forecast was made: t = 0,
    # 20, 40, 60, with the measurement of that step already estimated.
    assert [s.item() for s in model.forecast_at_step] == [1.0, 21.0, 41.0, 61.0]
    assert controller.t == 61
    assert controller.state["estimator_steps"].item() == 61.0
    assert controller.state["decisions"].item() == 4.0


def test_holds_the_chosen_action_and_commits_its_index():
    model = CatchModel(catch_x=0.0, catch_z=0.0)
    controller = fixed_set_controller(model)
    names = CandidateSet.from_config(recipe()["candidates"]).names
    below = measurement_at((0.0, 0.0, -0.005))[0]
    actions = [controller.step(below) for _ in range(20)]
    assert names[controller.last["next", CANDIDATE_INDEX].item()] == "forward_up/yaw+0.000"
    assert all(torch.equal(a, actions[0]) for a in actions)
    assert actions[0].tolist() == pytest.approx([0.0707107, 0.0, 0.0707107, 0.0])
    assert controller.last["next", CANDIDATE_COST].shape == (1, 28)
    assert torch.equal(controller.state["last_action"][0], actions[0])  # committed
    far = measurement_at((0.0, 0.0, 0.2))[0]
    assert controller.step(far).tolist() == pytest.approx([0.1, 0.0, 0.0, 0.0])  # t = 20


def test_batched_envs_plan_independently():
    controller = fixed_set_controller(CatchModel(), batch_size=3)
    x = measurement_at((0.0, 0.0, 0.2), batch=3)
    x[1, 2] = -0.005  # only env 1 is at the catch
    action = controller.step(x)
    assert action.shape == (3, 4)
    assert action[:, 2].tolist() == pytest.approx([0.0, 0.0707107, 0.0])
    assert controller.last[ESTIMATED_FORCE_MAP].shape == (3, 37)
    with pytest.raises(ValueError, match=r"shape \(3, 13\)"):
        controller.step(torch.zeros(13))


@pytest.mark.parametrize("name", ["cem", "mppi"])
def test_controller_runs_the_sampling_planners(name):
    torch.manual_seed(0)
    settings = recipe()
    settings["planner"] = name
    controller = HapticMPCController.from_recipe(settings, model=CatchModel(), batch_size=2)
    arm = {"arm_clearance": torch.full((2, 1), 0.2), "arm_normal": torch.tensor([[0.0, 0, 1]] * 2)}
    x = measurement_at((0, 0, 0.2), 2)
    actions = torch.stack([controller.step(x, **arm) for _ in range(21)])
    assert controller.decisions == 2
    assert not controller.env.advance_estimator  # one decision per rollout: nothing to chain
    assert controller.env.action_spec.is_in(actions)
    assert torch.equal(actions[0], actions[19]) and (actions[:, :, 0] > 0).all()


# --- safety ---------------------------------------------------------------------------------


def test_safety_stop_fires_whatever_the_planner_says():
    model = KinematicModel()
    env = HapticModelEnv(model, HapticCost())
    controller = StepController(HapticMPCPolicy(AdversarialPlanner(env), monitor()))
    quiet = measurement_at((0.1, 0.0, 0.0))[0]
    assert controller.step(quiet).tolist() == [0.25, 0.0, 0.0, 0.0]
    for _ in range(5):
        controller.step(quiet)
    pulled = measurement_at((0.1, 0.0, 0.0), force=(8.0, 0.0, 7.0))[0]  # |F| = 10.6 N
    assert controller.step(pulled).tolist() == [0.0] * 4
    assert controller.stopped.tolist() == [True]
    # Latched: quiet measurements and replanning (t = 20, 40) do not release it.
    assert all(controller.step(quiet).tolist() == [0.0] * 4 for _ in range(40))
    assert controller.decisions == 3
    assert controller.cause.tolist() == [StopCause.FORCE]
    controller.reset()
    assert controller.step(quiet).tolist() == [0.25, 0.0, 0.0, 0.0]


def test_safety_stop_on_leaving_the_workspace_per_env():
    controller = fixed_set_controller(KinematicModel(), batch_size=2)
    high = recipe()["safety"]["workspace_high"]
    x = measurement_at((0.0, 0.0, 0.0), batch=2)
    x[1, 0] = high[0] + 0.01  # env 1 reached beyond the box along +X
    action = controller.step(x)
    assert action[0].tolist() == pytest.approx([0.1, 0.0, 0.0, 0.0])
    assert action[1].tolist() == [0.0] * 4
    assert controller.cause.tolist() == [StopCause.NONE, StopCause.WORKSPACE]


def test_monitor_thresholds_latch_and_outputs():
    m = monitor()
    x = torch.zeros(3, 13)
    x[0, 7:10] = torch.tensor([6.0, 0.0, 8.0])  # exactly 10 N: allowed
    x[1, 7:10] = torch.tensor([0.0, -10.01, 0.0])
    stopped, cause = m.check(x, *m.initial_latch(3))
    assert stopped[:, 0].tolist() == [False, True, False]
    latched, _ = m.check(torch.zeros(3, 13), stopped, cause)
    assert latched[:, 0].tolist() == [False, True, False]
    assert m.gate(torch.ones(3, 4), latched)[:, 0].tolist() == [1.0, 0.0, 1.0]
    bad = torch.zeros(3, 13)
    bad[2, 0] = float("inf")
    stopped, cause = m.check(bad, *m.initial_latch(3))
    assert cause[:, 0].tolist() == [StopCause.NONE, StopCause.NONE, StopCause.INVALID]
    with pytest.raises(ValueError, match="low < high"):
        SafetyMonitor(10.0, [0.0, 0.0, 0.0], [1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="max_force"):
        SafetyMonitor(0.0, [0.0] * 3, [1.0] * 3)


def test_nan_measurement_raises_and_halts():
    controller = fixed_set_controller(KinematicModel())
    controller.step(torch.zeros(13))
    bad = torch.zeros(13)
    bad[8] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        controller.step(bad)
    assert controller.stopped.tolist() == [True]
    assert controller.cause.tolist() == [StopCause.INVALID]
    assert controller.step(torch.zeros(13)).tolist() == [0.0] * 4


def test_wrong_measurement_shape_raises():
    controller = fixed_set_controller(KinematicModel())
    with pytest.raises(ValueError, match=r"shape \(1, 13\) or \(13,\), got \(12,\)"):
        controller.step(torch.zeros(12))


def test_straight_line_baseline_shares_the_interface_and_the_monitor():
    baseline = StepController(StraightLinePolicy.from_recipe(RECIPE_PATH), batch_size=2)
    x = torch.zeros(2, 13)
    assert baseline.step(x).tolist() == [pytest.approx([0.1, 0.0, 0.0, 0.0])] * 2
    x[0, 9] = -11.0
    assert baseline.step(x)[:, 0].tolist() == pytest.approx([0.0, 0.1])
    assert baseline.step(torch.zeros(2, 13))[:, 0].tolist() == pytest.approx([0.0, 0.1])
    assert baseline.stopped.tolist() == [True, False] and baseline.t == 3
    with pytest.raises(ValueError, match="outside the action bounds"):
        StraightLinePolicy(monitor(), action=(-0.1, 0.0, 0.0, 0.0))
    settings = recipe()
    del settings["straight_line"]
    with pytest.raises(ValueError, match="straight_line.action"):
        StraightLinePolicy.from_recipe(settings)


# --- recipe and checkpoints -------------------------------------------------------------


def test_missing_checkpoints_raise_clear_errors(tmp_path):
    settings = recipe()
    with pytest.raises(ValueError, match="names no model checkpoints"):
        HapticMPCController.from_recipe(settings)
    settings["checkpoints"] = {
        "estimator": str(tmp_path / "estimator.pt"),
        "predictor": str(tmp_path / "predictor.pt"),
    }
    with pytest.raises(UserError, match="estimator checkpoint not found: .*estimator.pt"):
        HapticMPCController.from_recipe(settings)
    with pytest.raises(UserError, match="recipe not found: .*mpc.yaml"):
        HapticMPCController.from_recipe(tmp_path / "mpc.yaml", model=KinematicModel())


def test_recipe_builds_the_paper_controller():
    controller = fixed_set_controller(KinematicModel())
    assert isinstance(controller.planner, FixedSetPlanner)
    assert controller.env.horizon_steps == 20 and controller.policy.replan_every == 20
    assert controller.policy.safety.max_force == 10.0
    with pytest.raises(ValueError, match="missing"):
        HapticMPCController.from_recipe({"planner": "fixed_set"}, model=KinematicModel())
