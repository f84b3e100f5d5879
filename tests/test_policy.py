"""The controller is a TorchRL policy: env.rollout, a collector and partial resets run it."""

from __future__ import annotations

import functools
import warnings
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs import Compose, InitTracker, ParallelEnv, TensorDictPrimer, TransformedEnv

from hmpc import keys
from hmpc.config import load_recipe
from hmpc.envs import DressingConfig, DressingEnv
from hmpc.modules import ForceMapEstimator, HapticModel, MeasurementPredictor
from hmpc.mpc.planner import plan_decision
from hmpc.mpc.policy import HapticMPCPolicy
from hmpc.mpc.scripted import StraightLinePolicy
from hmpc.runtime.rollout import RowGroups, episode_summary, make_env, run_episodes

RECIPE = Path(__file__).parents[1] / "recipes" / "mpc.yaml"
CONFIG = DressingConfig(scenario="catch")


def _policy() -> HapticMPCPolicy:
    torch.manual_seed(0)
    model = HapticModel(ForceMapEstimator(), MeasurementPredictor()).eval()
    return HapticMPCPolicy.from_recipe(RECIPE, model=model)


def _algorithm_1_by_hand(policy: HapticMPCPolicy, steps: int) -> torch.Tensor:
    """Algorithm 1 written out step by step on a plain DressingEnv: the reference."""
    env = DressingEnv(CONFIG, batch_size=2, seed=0)
    model, safety = policy.model, policy.safety
    td = env.reset()
    state = model.initial_state(2)
    held = torch.zeros(2, 4)
    stopped, cause = safety.initial_latch(2)
    actions = []
    with torch.no_grad():
        for t in range(steps):
            x = td[keys.MEASUREMENT]
            stopped, cause = safety.check(x, stopped, cause)
            _, state = model.estimate(x, state)
            if t % policy.replan_every == 0:
                view = TensorDict({keys.MEASUREMENT: x, keys.MODEL_STATE: state}, [2])
                view.update(td.select(keys.ARM_CLEARANCE, keys.ARM_NORMAL))  # the clearance
                plan = plan_decision(policy.planner, view)
                state = model.commit(state, plan.forecast, plan.index)
                held = policy.env.action_spec.project(plan.action)
            td[keys.ACTION] = safety.gate(held, stopped)
            actions.append(td[keys.ACTION])
            td = env.step(td)["next"]
    return torch.stack(actions, 1)


def test_env_rollout_gives_the_actions_of_the_step_loop():
    policy = _policy()
    env = make_env(CONFIG, policy, batch_size=2, seed=0)
    rollout = env.rollout(25, policy)
    expected = _algorithm_1_by_hand(policy, 25)
    torch.testing.assert_close(rollout[keys.ACTION], expected, rtol=0, atol=0)
    assert rollout[keys.DECIDED][0, :, 0].nonzero().flatten().tolist() == [0, 20]
    assert rollout[keys.POLICY_STEP][0, :, 0].tolist() == list(range(25))
    # The estimator's state advanced every step: it is not the initial (zero) state.
    assert rollout["next", keys.MODEL_STATE, keys.ESTIMATOR_H].abs().sum() > 0


def test_a_collector_runs_the_policy_and_keeps_its_state_between_batches():
    policy = _policy()
    env = make_env(CONFIG, policy, batch_size=2, seed=0)
    collector = Collector(
        env, policy, frames_per_batch=6, total_frames=12, auto_register_policy_transforms=False
    )
    batches = [batch.clone() for batch in collector]
    collector.shutdown()
    assert [b.batch_size for b in batches] == [torch.Size([2, 3])] * 2
    assert batches[1][keys.POLICY_STEP][:, 0, 0].tolist() == [3, 3]
    assert batches[0][keys.DECIDED][:, :, 0].tolist() == [[True, False, False]] * 2
    assert policy.env.action_spec.is_in(batches[0][keys.ACTION][:, 0])


def _primers(env) -> list[TensorDictPrimer]:
    transforms = env.transform if isinstance(env.transform, Compose) else [env.transform]
    return [t for t in transforms if isinstance(t, TensorDictPrimer)]


@pytest.mark.parametrize("declared", [True, False], ids=["make_env", "bare_env"])
def test_a_collector_registers_the_policys_one_primer_without_a_warning(declared):
    # torchrl's collectors append the transforms a policy needs (auto_register_policy_transforms;
    # the default from torchrl 0.16) and warn until then when the env lacks them. The policy's
    # primer is its whole state, F and G's LSTM states under model_state included: the
    # collector takes it, not the LSTMModules' own, and adds nothing the env already has.
    policy = _policy()
    if declared:
        env = make_env(CONFIG, policy, batch_size=2, seed=0)
    else:
        env = TransformedEnv(DressingEnv(CONFIG, batch_size=2, seed=0))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        collector = Collector(
            env, policy, frames_per_batch=4, total_frames=4, auto_register_policy_transforms=True
        )
        batch = next(iter(collector)).clone()
        used = collector.env
        if declared:  # torchrl 0.15's default (None) finds nothing missing either
            Collector(env, policy, frames_per_batch=4, total_frames=4).shutdown()
    collector.shutdown()
    assert not [w for w in caught if "missing transforms required" in str(w.message)]
    (primer,) = _primers(used)
    assert set(primer.primers.keys(True, True)) == set(policy.state_spec().keys(True, True))
    trackers = [t for t in used.transform if isinstance(t, InitTracker)]
    assert len(trackers) == 1
    assert keys.ESTIMATOR_H not in batch.keys()  # no LSTMModule primer at the root
    assert batch[keys.DECIDED][:, 0, 0].tolist() == [True, True]


def test_a_partial_reset_resets_only_that_envs_state():
    policy = _policy()
    env = make_env(CONFIG, policy, batch_size=2, seed=0)
    td = env.reset()
    for _ in range(3):
        td = env.step(policy(td))
        td = env.step_mdp(td)
    before = td.clone()
    td.set("_reset", torch.tensor([[True], [False]]))
    td = env.reset(td)
    assert td[keys.IS_INIT][:, 0].tolist() == [True, False]
    assert td[keys.POLICY_STEP][:, 0].tolist() == [0, 3]
    out = policy(td)
    assert out["next", keys.POLICY_STEP][:, 0].tolist() == [1, 4]
    assert out[keys.DECIDED][:, 0].tolist() == [True, False]  # env 0 starts a trial: decides
    # env 1 continued from its own state; env 0 started from the model's initial state.
    fresh = policy.model.initial_state(1)
    _, expected0 = policy.model.estimate(out[keys.MEASUREMENT][:1], fresh)
    _, expected1 = policy.model.estimate(out[keys.MEASUREMENT][1:], before[keys.MODEL_STATE][1:])
    h = out["next", keys.MODEL_STATE, keys.ESTIMATOR_H]
    torch.testing.assert_close(h[0], expected0[keys.ESTIMATOR_H][0])
    torch.testing.assert_close(h[1], expected1[keys.ESTIMATOR_H][0])
    torch.testing.assert_close(out[keys.ACTION][1], before[keys.HELD_ACTION][1])  # still held


def test_row_groups_drive_slices_of_one_env_and_episodes_end_at_done():
    mpc, line = _policy(), StraightLinePolicy.from_recipe(RECIPE)
    policy = RowGroups([mpc, line], rows=1)
    env = make_env(CONFIG, policy, batch_size=2, seed=0)
    rollout = run_episodes(env, policy, max_steps=30)
    assert rollout[keys.ACTION][1, :, 0].unique().tolist() == [0.10000000149011612]
    summary = episode_summary(rollout, [keys.SUCCESS])
    assert summary["steps"].tolist() == [30, 30] and summary[keys.SUCCESS].shape == (2,)
    # Only the MPC rows carry a moving estimator state; the straight line's rows keep zeros.
    h = rollout["next", keys.MODEL_STATE, keys.ESTIMATOR_H]
    assert h[0].abs().sum() > 0 and h[1].abs().sum() == 0


def test_row_groups_keep_each_planners_own_number_of_costs():
    fixed = _policy()
    recipe = {**load_recipe(RECIPE), "planner": "cem"}
    cem = HapticMPCPolicy.from_recipe(recipe, model=fixed.model)
    policy = RowGroups([fixed, cem], rows=1)
    env = make_env(CONFIG, policy, batch_size=2, seed=0)
    costs = run_episodes(env, policy, max_steps=3)["next", keys.CANDIDATE_COST][:, -1]
    assert costs.shape == (2, 28)  # the fixed set's 28; CEM scores its one action
    assert costs[0].isfinite().all() and costs[1, 0].isfinite() and costs[1, 1:].isnan().all()


def test_several_batch_dims_act_as_one_flat_batch():
    policy = _policy()
    flat = policy.initial_state(2)
    flat[keys.MEASUREMENT] = torch.tensor([[0.0] * 13, [0.05] + [0.0] * 12])
    flat[keys.IS_INIT] = torch.ones(2, 1, dtype=torch.bool)
    flat[keys.ARM_CLEARANCE] = torch.tensor([[0.2], [0.025]])  # env 1 close: the constraint acts
    flat[keys.ARM_NORMAL] = torch.tensor([[0.0, 0.0, 1.0]] * 2)
    nested = policy(flat.clone().reshape(2, 1))
    expected = policy(flat.clone())
    assert nested.batch_size == (2, 1)
    torch.testing.assert_close(nested[keys.ACTION][:, 0], expected[keys.ACTION])
    torch.testing.assert_close(
        nested["next", keys.MODEL_STATE, keys.ESTIMATOR_H][:, 0],
        expected["next", keys.MODEL_STATE, keys.ESTIMATOR_H],
    )


@pytest.mark.slow  # two worker processes, each compiling the solver: ~2 min on 2 cores
def test_a_parallel_env_runs_the_policy():
    policy = _policy()
    make = functools.partial(make_env, CONFIG, policy, 1)
    env = ParallelEnv(2, make, mp_start_method="spawn")
    try:
        rollout = env.rollout(25, policy)
    finally:
        env.close()
    assert rollout.batch_size == (2, 1, 25)
    assert rollout[keys.POLICY_STEP][:, 0, :, 0].tolist() == [list(range(25))] * 2
    assert rollout[keys.DECIDED][:, 0, :, 0].sum(-1).tolist() == [2, 2]
