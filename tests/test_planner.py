"""Candidates, the model env and the planners on hand-made models with known answers."""

import pytest
import torch
from mpc_fakes import CatchModel, KinematicModel, ScriptedModel, measurement_at, recipe
from tensordict import TensorDict
from torchrl.envs.utils import step_mdp

from hmpc.keys import (
    ACTION,
    CANDIDATE_COST,
    CANDIDATE_INDEX,
    CONTROL_DT,
    MAX_SPEED,
    MAX_YAW_STEP,
    MEASUREMENT,
    MODEL_STATE,
    TAXELS_FIST,
    TAXELS_FOREARM,
    TAXELS_UPPER_ARM,
    YAW,
)
from hmpc.mpc.candidates import N_CANDIDATES, CandidateSet, validate_candidates
from hmpc.mpc.cost import HapticCost
from hmpc.mpc.model_env import HapticModelEnv
from hmpc.mpc.planner import FixedSetPlanner, build_planner, chains_decisions, plan_decision


@pytest.fixture
def candidates() -> CandidateSet:
    return CandidateSet.from_config(recipe()["candidates"])


def start(model, position, batch: int = 1) -> TensorDict:
    """The planner's input after one estimator step at ``position``."""
    x = measurement_at(position, batch)
    _, state = model.estimate(x, model.initial_state(batch))
    return TensorDict({MEASUREMENT: x, MODEL_STATE: state}, batch_size=[batch])


def brute_force_costs(model, x, candidates, horizon, weights=None):
    """Equation (1) written out independently of HapticCost, one candidate at a time."""
    weights = torch.ones(37) if weights is None else weights
    costs = []
    for action in candidates:
        position = x[0, :3] + action[:3] * horizon * CONTROL_DT
        final = torch.zeros(13)
        final[:3] = position
        force = (model.force_at(final).abs() * weights).sum()
        vx, d_yaw = action[0], action[3].abs()
        costs.append(0.5 * force**2 - 20.0 * horizon * vx + 0.5 * horizon * d_yaw)
    return torch.stack(costs)


# --- the candidate set ------------------------------------------------------------------


def test_recipe_set_has_28_forward_candidates_with_the_needed_motions(candidates):
    a = candidates.actions
    assert a.shape == (N_CANDIDATES, 4) == (28, 4)
    assert (a[:, 0] >= 0).all(), "never backwards"
    assert (a[:, :3].abs() <= MAX_SPEED).all() and (a[:, 3].abs() <= MAX_YAW_STEP).all()
    assert torch.allclose(a[:, :3].norm(dim=-1), torch.full((28,), 0.1))
    forward = a[candidates.index("forward/yaw+0.000")]
    assert forward.tolist() == pytest.approx([0.1, 0.0, 0.0, 0.0])
    lower = a[candidates.index("down/yaw+0.000")]
    raise_ = a[candidates.index("up/yaw+0.000")]
    assert lower[2] < 0 < raise_[2] and lower[0] == 0 == raise_[0]
    upper_arm = a[candidates.index("along_upper_arm/yaw+0.000")]
    assert upper_arm[1] == pytest.approx(0.1) and upper_arm[0] == 0
    turns = a[a[:, 3] > 0]
    assert len(turns) == 14 and (turns[:, 3] <= MAX_YAW_STEP).all()
    assert len(set(candidates.names)) == 28


def _config(**changes):
    config = recipe()["candidates"]
    config.update(changes)
    return config


def test_backward_direction_is_rejected_by_name():
    directions = dict(_config()["directions"])
    directions.pop("up")
    directions["retreat"] = [-1.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="'retreat'.*backwards"):
        CandidateSet.from_config(_config(directions=directions))


def test_wrong_candidate_count_is_rejected():
    directions = dict(_config()["directions"])
    directions.pop("up")
    with pytest.raises(ValueError, match="6 directions x 4 yaw steps = 24.*28"):
        CandidateSet.from_config(_config(directions=directions))
    short = CandidateSet.from_config(_config(yaw_steps=[0.0, 0.01, 0.02]), count=21)
    env = HapticModelEnv(KinematicModel(), HapticCost())
    with pytest.raises(ValueError, match="expected 28 candidate actions, got 21"):
        FixedSetPlanner(env, short)


def test_out_of_bounds_candidates_are_rejected_by_name():
    with pytest.raises(ValueError, match=r"candidate 3 \(forward/yaw\+0.030\).*d_yaw"):
        CandidateSet.from_config(_config(yaw_steps=[-0.01, 0.0, 0.01, 0.03]))
    with pytest.raises(ValueError, match="speed"):
        CandidateSet.from_config(_config(speed=0.3))
    with pytest.raises(ValueError, match="non-zero"):
        CandidateSet.from_config(_config(directions={**_config()["directions"], "up": [0, 0, 0]}))
    with pytest.raises(ValueError, match="exactly"):
        CandidateSet.from_config({**_config(), "spede": 0.1})


def test_validate_candidates_names_the_offending_row(candidates):
    bad = candidates.actions.clone()
    bad[5, 0] = -0.01
    with pytest.raises(ValueError, match=r"candidate 5 \(forward_down/yaw\+0.000\).*backwards"):
        validate_candidates(bad, candidates.names)
    bad = candidates.actions.clone()
    bad[7, 1] = 0.3
    with pytest.raises(ValueError, match=r"candidate 7.*\|vy\| = 0.3"):
        validate_candidates(bad)
    bad = candidates.actions.clone()
    bad[9] = bad[2]
    with pytest.raises(ValueError, match="candidates 2 and 9 are the same"):
        validate_candidates(bad)
    bad[9, 0] = float("nan")
    with pytest.raises(ValueError, match="candidate 9: not finite"):
        validate_candidates(bad)
    with pytest.raises(ValueError, match=r"shape \(N, 4\)"):
        validate_candidates(torch.zeros(28, 3))


# --- the fixed-set planner ----------------------------------------------------------------


def test_planner_avoids_the_catch_and_matches_brute_force(candidates):
    model = CatchModel(catch_x=0.0, catch_z=0.0)
    env = HapticModelEnv(model, HapticCost(), horizon_steps=20)
    planner = FixedSetPlanner(env, candidates)
    td = start(model, position=(0.0, 0.0, -0.005))  # at the catch, 5 mm below the seam height
    plan = planner.plan(td)
    expected = brute_force_costs(model, td[MEASUREMENT], candidates.actions, 20)
    assert torch.allclose(plan.costs[0], expected, atol=1e-3)
    assert plan.index.item() == expected.argmin().item()
    assert candidates.names[plan.index.item()] == "forward_up/yaw+0.000"
    assert torch.equal(plan.action[0], candidates.actions[plan.index.item()])
    # Far from the catch the cheapest candidate is straight ahead.
    far = planner.plan(start(model, position=(0.0, 0.0, 0.1)))
    assert candidates.names[far.index.item()] == "forward/yaw+0.000"


def test_one_batched_model_call_for_all_envs_and_candidates(candidates):
    model = CatchModel()
    planner = FixedSetPlanner(HapticModelEnv(model, HapticCost()), candidates)
    td = start(model, position=(0.0, 0.0, -0.005), batch=4)
    td[MEASUREMENT][1:, 2] = 0.1  # envs 1..3 are above the seam height: no catch
    out = planner(td)
    assert len(model.forecast_actions) == 1
    assert model.forecast_actions[0].shape == (4, 28, 4)
    names = [candidates.names[i] for i in out[CANDIDATE_INDEX].tolist()]
    assert names == ["forward_up/yaw+0.000"] + ["forward/yaw+0.000"] * 3
    assert out[CANDIDATE_COST].shape == (4, 28)
    assert torch.equal(out[ACTION], candidates.actions[out[CANDIDATE_INDEX]])


def test_planner_costs_equal_the_env_reward_of_each_candidate(candidates):
    model = CatchModel()
    env = HapticModelEnv(model, HapticCost(), horizon_steps=5)
    plan = FixedSetPlanner(env, candidates).plan(start(model, (0.0, 0.0, -0.005), batch=2))
    expanded = start(model, (0.0, 0.0, -0.005), batch=2).unsqueeze(-1).expand(2, 28).clone()
    expanded[ACTION] = candidates.actions.expand(2, 28, 4)
    reward = env.step(expanded)["next", "reward"]
    assert torch.allclose(-reward.squeeze(-1), plan.costs, atol=1e-4)


@pytest.mark.parametrize("horizon", [1, 5, 20, 100])
def test_horizon_selects_the_predicted_step(candidates, horizon):
    # Everything meets 10 N except one candidate per horizon, which meets 1 N exactly there.
    table = torch.full((28, 100), 10.0)
    cheap_at = {1: 3, 5: 11, 20: 17, 100: 24}
    for step, k in cheap_at.items():
        table[k, step - 1] = 1.0
    model = ScriptedModel(candidates.actions, table, [TAXELS_FOREARM] * 28)
    force_only = HapticCost(w_progress=0.0, w_yaw=0.0)
    planner = FixedSetPlanner(HapticModelEnv(model, force_only, horizon_steps=horizon), candidates)
    plan = planner.plan(start(model, (0.0, 0.0, 0.0)))
    assert plan.index.item() == cheap_at[horizon]
    assert model.forecast_actions[-1].shape == (1, 28, 4)


def test_taxel_mask_changes_the_choice(candidates):
    table = torch.full((28, 20), 10.0)
    fist_load, forearm_load = candidates.index("up/yaw+0.000"), candidates.index("down/yaw+0.000")
    table[fist_load] = 2.0  # 2 N on the fist
    table[forearm_load] = 3.0  # 3 N on the forearm
    taxels = [TAXELS_UPPER_ARM] * 28
    taxels[fist_load], taxels[forearm_load] = TAXELS_FIST, TAXELS_FOREARM
    model = ScriptedModel(candidates.actions, table, taxels)

    def choice(parts):
        cost = HapticCost(w_progress=0.0, w_yaw=0.0, taxels=parts)
        plan = FixedSetPlanner(HapticModelEnv(model, cost), candidates).plan(
            start(model, (0, 0, 0))
        )
        return plan.index.item()

    assert choice(["fist", "forearm", "upper_arm"]) == fist_load  # 2 N < 3 N < 10 N
    assert choice(["fist", "upper_arm"]) == forearm_load  # the forearm's 3 N is ignored
    assert choice(["forearm", "upper_arm"]) == fist_load


def test_fist_only_cost_ignores_a_forearm_catch(candidates):
    model = CatchModel(taxels=TAXELS_FOREARM)
    below = (0.0, 0.0, -0.005)
    whole_arm = FixedSetPlanner(HapticModelEnv(model, HapticCost()), candidates)
    fist_only = FixedSetPlanner(HapticModelEnv(model, HapticCost(taxels=["fist"])), candidates)
    assert (
        candidates.names[whole_arm.plan(start(model, below)).index.item()] == "forward_up/yaw+0.000"
    )
    assert candidates.names[fist_only.plan(start(model, below)).index.item()] == "forward/yaw+0.000"


def test_gripper_frame_cost_reads_the_measured_yaw(candidates):
    """Free of force, the planner goes where the gripper heads: +X at yaw 0, +Y at yaw pi/2."""
    model = KinematicModel()  # zero force everywhere
    cost = HapticCost(direction_frame="gripper")
    planner = FixedSetPlanner(HapticModelEnv(model, cost), candidates)
    td = start(model, (0.0, 0.0, 0.0), batch=2)
    td[MEASUREMENT][1, YAW] = torch.pi / 2
    names = [candidates.names[i] for i in planner.plan(td).index.tolist()]
    assert names == ["forward/yaw+0.000", "along_upper_arm/yaw+0.000"]


# --- the model env -----------------------------------------------------------------------


def test_model_env_step_carries_the_recurrent_state():
    model = KinematicModel()
    env = HapticModelEnv(model, HapticCost(), horizon_steps=20)
    assert MODEL_STATE in env.observation_spec.keys()
    assert not env.batch_locked
    td = env.reset(TensorDict(batch_size=[2]))
    held = torch.tensor([[0.1, 0.0, 0.0, 0.0], [0.0, 0.1, 0.0, 0.01]])
    for _ in range(3):
        td = step_mdp(env.step(td.set(ACTION, held)))  # next observation -> root
    assert td[MODEL_STATE].batch_size == (2,)
    assert td[MODEL_STATE, "decisions"].squeeze(-1).tolist() == [3.0, 3.0]
    assert td[MODEL_STATE, "estimator_steps"].squeeze(-1).tolist() == [60.0, 60.0]
    assert torch.equal(td[MODEL_STATE, "last_action"], held)
    # Three decisions of 0.2 s at 0.1 m/s: 6 cm along the held direction.
    assert torch.allclose(td[MEASUREMENT][:, :3], torch.tensor([[0.06, 0, 0], [0, 0.06, 0]]))
    assert td[MEASUREMENT][1, 6].item() == pytest.approx(0.6)  # 60 steps x 0.01 rad
    # Without advance_estimator only G's state moves: F never saw the predictions.
    quick = HapticModelEnv(model, HapticCost(), horizon_steps=20, advance_estimator=False)
    td = quick.reset(TensorDict(batch_size=[2]))
    for _ in range(3):
        td = step_mdp(quick.step(td.set(ACTION, held)))
    assert td[MODEL_STATE, "decisions"].squeeze(-1).tolist() == [3.0, 3.0]
    assert td[MODEL_STATE, "estimator_steps"].squeeze(-1).tolist() == [0.0, 0.0]


def test_model_env_rejects_bad_inputs():
    env = HapticModelEnv(KinematicModel(), HapticCost())
    td = env.reset(TensorDict(batch_size=[2]))
    with pytest.raises(ValueError, match="actions must have shape"):
        env.score(td, torch.zeros(2, 4))
    with pytest.raises(ValueError, match="end in 4"):
        env.score(td, torch.zeros(2, 28, 3))
    td[MEASUREMENT][0, 8] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        env.score(td, torch.zeros(2, 28, 4))
    with pytest.raises(ValueError, match="horizon_steps"):
        HapticModelEnv(KinematicModel(), HapticCost(), horizon_steps=0)


# --- CEM and MPPI on the same env ----------------------------------------------------------


@pytest.mark.parametrize("name", ["cem", "mppi"])
@pytest.mark.parametrize("planning_horizon", [1, 2])
def test_sampling_planners_run_and_stay_in_the_forward_hemisphere(name, planning_horizon):
    torch.manual_seed(0)
    model = CatchModel()
    env = HapticModelEnv(model, HapticCost(), advance_estimator=planning_horizon > 1)
    settings = recipe()
    settings["planner"] = name
    settings[name]["planning_horizon"] = planning_horizon
    planner = build_planner(settings, env)
    td = start(model, (0.0, 0.0, 0.1), batch=3)  # no catch: progress is all that counts
    plan = plan_decision(planner, td)
    assert plan.action.shape == (3, 4)
    assert env.action_spec.is_in(plan.action)
    assert (plan.action[:, 0] > 0.2).all(), "J rewards +X speed linearly: near the 0.25 bound"
    sampled = torch.cat([a.reshape(-1, 4) for a in model.forecast_actions])
    assert len(sampled) > 3 * settings[name]["num_candidates"]
    assert (sampled[:, 0] >= 0).all(), "samples projected into the +X hemisphere"
    assert (sampled[:, :3].abs() <= MAX_SPEED).all() and (sampled[:, 3].abs() <= MAX_YAW_STEP).all()
    assert plan.costs.shape == (3, 1) and plan.index.tolist() == [0, 0, 0]


def test_build_planner_rejects_bad_settings(candidates):
    env = HapticModelEnv(KinematicModel(), HapticCost())
    settings = recipe()
    assert isinstance(build_planner(settings, env, candidates), FixedSetPlanner)
    with pytest.raises(ValueError, match="unknown planner 'ilqr'"):
        build_planner({**settings, "planner": "ilqr"}, env, candidates)
    with pytest.raises(ValueError, match="needs the candidate set"):
        build_planner(settings, env)
    with pytest.raises(ValueError, match="top_k must be <="):
        build_planner({**settings, "planner": "cem", "cem": {**settings["cem"], "top_k": 100}}, env)
    with pytest.raises(ValueError, match="needs exactly"):
        build_planner({**settings, "planner": "mppi", "mppi": settings["cem"]}, env)
    with pytest.raises(ValueError, match="temperature must be > 0"):
        build_planner(
            {**settings, "planner": "mppi", "mppi": {**settings["mppi"], "temperature": 0}}, env
        )
    chained = {**settings, "planner": "cem", "cem": {**settings["cem"], "planning_horizon": 3}}
    assert chains_decisions(chained) and not chains_decisions(settings)
    quick = HapticModelEnv(KinematicModel(), HapticCost(), advance_estimator=False)
    with pytest.raises(ValueError, match="advance_estimator=True"):
        build_planner(chained, quick)
