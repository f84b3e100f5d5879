"""The oracle planner scores candidates on exact clones of the simulator."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml

from hmpc import keys
from hmpc.envs import DressingConfig, DressingEnv
from hmpc.keys import GRIPPER_COLLISION
from hmpc.mpc.candidates import CandidateSet
from hmpc.mpc.cost import HapticCost
from hmpc.mpc.oracle import OraclePlanner, OraclePolicy
from hmpc.mpc.policy import StepController
from hmpc.runtime.rollout import make_env, run_episodes

RECIPE = yaml.safe_load((Path(__file__).parents[1] / "recipes" / "mpc.yaml").read_text())


def test_oracle_costs_are_true_rollouts_and_it_picks_the_minimum():
    cfg = DressingConfig(scenario="full_arm", velocity_noise=0.0)
    env = DressingEnv(cfg, batch_size=1)
    td = env.reset()
    for _ in range(40):  # move into the sleeve so that forces differ between candidates
        td[keys.ACTION] = torch.tensor([[0.25, 0.0, 0.0, 0.0]])
        td = env.step(td)["next"]
    candidates = CandidateSet.from_config(RECIPE["candidates"])
    cost = HapticCost.from_config(RECIPE["cost"])
    oracle = OraclePlanner(cfg, 1, candidates, cost, horizon_steps=5)
    plan = oracle.plan(env)
    assert not plan.failed.any()  # 5 steps at 0.1 m/s end nothing: the minimum J is chosen
    assert plan.index.item() == plan.costs.argmin().item()
    assert torch.equal(plan.action[0], candidates.actions[plan.index[0]])
    # Replay two candidates by hand on a clone: the oracle's costs are those rollouts.
    for k in (0, int(plan.index[0])):
        clone = DressingEnv(cfg, batch_size=1)
        clone.set_state(env.get_state(), list(env.participants))
        step = td.clone()
        for _ in range(5):
            step[keys.ACTION] = candidates.actions[k : k + 1]
            step = clone.step(step)["next"]
        yaw = td[keys.MEASUREMENT][:, keys.YAW]
        expected = cost(step[keys.FORCE_MAP], candidates.actions[k], 5, yaw)
        torch.testing.assert_close(plan.costs[0, k], expected[0, 0], rtol=1e-4, atol=1e-4)


def test_oracle_ranks_with_the_learned_controllers_clearance_constraint():
    """From the recipe the oracle adds the same clearance cost as the learned MPC, computed
    from the env's measured clearance: with the arm 2.5 cm below the gripper, a candidate
    that keeps 3 cm after its hold wins over the cheaper ones that sink toward the skin."""
    cfg = DressingConfig(scenario="full_arm", velocity_noise=0.0)
    env = DressingEnv(cfg, batch_size=1)
    env.reset()
    plain = OraclePlanner(
        cfg,
        1,
        CandidateSet.from_config(RECIPE["candidates"]),
        HapticCost.from_config(RECIPE["cost"]),
        RECIPE["horizon_steps"],
    )
    clear = OraclePlanner.from_recipe(RECIPE, cfg, 1)
    assert clear.clearance is not None
    state = env.get_state()
    state["observation", keys.ARM_CLEARANCE] = torch.tensor([[0.025]])
    state["observation", keys.ARM_NORMAL] = torch.tensor([[0.0, 0.0, 1.0]])
    before = plain.plan_from_state(state, list(env.participants))
    after = clear.plan_from_state(state, list(env.participants))
    actions = clear.candidates
    expected = clear.clearance(
        torch.tensor([[0.025]]), torch.tensor([[0.0, 0.0, 1.0]]), actions[None]
    )
    torch.testing.assert_close(after.costs - before.costs, expected, rtol=1e-5, atol=1e-3)
    keeps_clear = 0.025 + clear.clearance.hold_s * actions[:, 2] >= 0.03
    assert keeps_clear.any() and not keeps_clear[before.index[0]]
    assert keeps_clear[after.index[0]]


@pytest.mark.slow  # 1,500 steps with 28 clones per decision: ~2 min
def test_oracle_controller_dresses_the_full_arm_past_the_elbow():
    """The cost and the 28 candidates can dress the default arm: scored on the true simulator
    (the learned model's upper bound), the seam passes the elbow with no safety stop."""
    cfg = DressingConfig(scenario="full_arm")
    env = DressingEnv(cfg, batch_size=1, seed=0)
    td = env.reset()
    oracle = StepController(OraclePolicy.from_recipe(RECIPE, env))
    path = []
    for _ in range(1500):  # 15 s
        td[keys.ACTION] = oracle.step(td[keys.MEASUREMENT])
        td = env.step(td)["next"]
        path.append(td[keys.MEASUREMENT][0, keys.POS])
        if td["done"].any():
            break
    assert not td[keys.SAFETY_STOP].any() and not oracle.stopped.any()
    assert not td[keys.SIM_ERROR].any() and not td[GRIPPER_COLLISION].any()
    assert td[keys.SUCCESS].all(), "the seam did not pass the elbow"
    path = torch.stack(path)
    # It turned at the elbow: the gripper moved along the upper arm (+Y) after reaching it.
    elbow_x = env.participants[0].joints()["elbow"][0]
    assert path[:, 0].max() > elbow_x and path[-1, 1] - path[0, 1] > 0.1


def test_oracle_controller_answers_to_the_safety_monitor():
    cfg = DressingConfig(scenario="full_arm")
    env = DressingEnv(cfg, batch_size=1, seed=0)
    td = env.reset()
    oracle = StepController(OraclePolicy.from_recipe(RECIPE, env, horizon_steps=1))
    assert oracle.step(td[keys.MEASUREMENT])[0, 0] > 0  # the oracle moves forward...
    loaded = td[keys.MEASUREMENT].clone()
    loaded[:, keys.FORCE] = torch.tensor([12.0, 0.0, 0.0])  # ...until 12 N at the gripper
    assert torch.equal(oracle.step(loaded), torch.zeros(1, 4)) and oracle.stopped.all()
    assert torch.equal(oracle.step(td[keys.MEASUREMENT]), torch.zeros(1, 4))  # latched
    planned = _count_plans(oracle.policy.planner)
    for _ in range(18):  # through the next decision (step 20): a halted env is not planned for
        assert torch.equal(oracle.step(td[keys.MEASUREMENT]), torch.zeros(1, 4))
    assert oracle.decisions == 2 and planned == []


def _count_plans(planner: OraclePlanner) -> list[int]:
    """The number of envs of every plan ``planner`` makes from now on (a list it appends to)."""
    batches: list[int] = []
    plan = planner.plan_from_state
    planner.plan_from_state = lambda state, participants: (
        batches.append(len(participants)) or plan(state, participants)
    )
    return batches


class _EveryRowOracle(OraclePolicy):
    """The oracle as it was: it planned for every env it drives at every decision."""

    def decide(self, tensordict, state, x, due):
        return self.plan_now().action


def test_oracle_controller_plans_only_for_live_envs_with_the_same_decisions():
    """Envs whose trial has ended (env 1 starts beyond the env's reach, env 2 beyond the safety
    monitor's box too) are not planned for after it; env 0's trial is bit-identical to that of
    the oracle that planned for all three."""
    cfg = DressingConfig(scenario="full_arm")
    start = torch.tensor([[0.0, 0.0, 0.0], [0.76, 0.0, 0.3], [0.95, 0.0, 0.3]])
    rollouts, planned = [], []
    for kind in (OraclePolicy, _EveryRowOracle):
        env = make_env(cfg, batch_size=3, seed=0)
        base = env.base_env
        start[0] = base.scenario.start_position(base.participants[0], float(base.rim_drop[0]), None)
        env.base_env.set_start_positions(start)
        policy = kind.from_recipe(RECIPE, env.base_env, horizon_steps=1)
        env.append_transform(policy.make_tensordict_primer())
        batches = _count_plans(policy.planner)
        rollouts.append(run_episodes(env, policy, 41))
        planned.append(batches)
    assert planned == [[3, 1, 1], [3, 3, 3]]
    new, old = rollouts
    assert new["next", "done"][1:, 1:].all() and not new["next", "done"][0].any()
    for key in (keys.ACTION, ("next", keys.MEASUREMENT), ("next", keys.FORCE_MAP)):
        assert torch.equal(new[key][0], old[key][0])
