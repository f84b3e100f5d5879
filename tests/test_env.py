"""The dressing simulator: physics tests (force balance, strain, contact, catches) and TorchRL.

Each scripted trajectory runs once per module (fixtures) and several tests read it.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from hmpc import keys
from hmpc.envs import DressingConfig, DressingEnv
from hmpc.envs.dressing.anthropometry import ANTHROPOMETRY_RANGES, Anthropometry
from hmpc.envs.dressing.env import settled_sleeve
from hmpc.envs.dressing.garment import GarmentConfig
from hmpc.envs.dressing.scenarios import Scenario, get_scenario, register_scenario

SPEED = 0.1  # m/s, the paper's straight-line pull


def nanmax(x: torch.Tensor) -> float:
    return torch.nan_to_num(x, nan=-math.inf).max().item()


def run(env: DressingEnv, policy, max_steps: int) -> dict[str, torch.Tensor]:
    """Rolls ``policy(step, env) -> (B, 4)`` until every env is done; stacks the readings."""
    td = env.reset()
    log: dict[str, list[torch.Tensor]] = {
        k: []
        for k in (
            "pos",
            "force",
            "fmap",
            "strain",
            "sdf",
            "inside",
            "progress",
            "done",
            "safety",
            "success",
            "sim_error",
        )
    }
    done = torch.zeros(env.batch_size[0], dtype=torch.bool)
    for t in range(max_steps):
        td[keys.ACTION] = policy(t, env)
        nxt = env.step(td)["next"]
        still = ~done  # readings after an env is done are not part of its trial
        log["pos"].append(
            torch.where(still[:, None], nxt[keys.MEASUREMENT][:, keys.POS], torch.nan)
        )
        log["force"].append(
            torch.where(
                still,
                torch.linalg.vector_norm(nxt[keys.MEASUREMENT][:, keys.FORCE], dim=-1),
                torch.nan,
            )
        )
        log["fmap"].append(nxt[keys.FORCE_MAP])
        log["strain"].append(env.edge_strain())
        log["sdf"].append(env.arm_signed_distance().amin(-1))
        for k, key in (
            ("inside", keys.ARM_IN_SLEEVE),
            ("progress", keys.PROGRESS),
            ("safety", keys.SAFETY_STOP),
            ("success", keys.SUCCESS),
            ("sim_error", keys.SIM_ERROR),
            ("done", "done"),
        ):
            log[k].append(nxt[key][:, 0])
        done = done | nxt["done"][:, 0]
        if done.all():
            break
        td = nxt
    return {k: torch.stack(v) for k, v in log.items()}


def straight(vz_after: float | None = None, lower_from_x: float = math.inf):
    """+X at SPEED; with ``vz_after``, descend at that speed once past ``lower_from_x``."""

    def policy(t: int, env: DressingEnv) -> torch.Tensor:
        a = torch.zeros(env.batch_size[0], 4)
        a[:, 0] = SPEED
        if vz_after is not None:
            lowering = env._pos[:, 0] >= lower_from_x
            a[lowering, 2] = vz_after
        return a

    return policy


# --- 1, 2: at rest --------------------------------------------------------------------------
def test_rest_gripper_force_equals_garment_weight():
    env = DressingEnv(DressingConfig(scenario="full_arm"), batch_size=1)
    _, tare = settled_sleeve(env.config.garment, env.config.solver, env.config.settle_steps, "cpu")
    weight = env.garment_weight
    assert tare[2].item() == pytest.approx(-weight, rel=0.05)
    assert torch.linalg.vector_norm(tare[:2]).item() < 0.05 * weight
    # Held still, well in front of the fist, the untared reading stays the weight.
    td = env.reset()
    for _ in range(30):
        td[keys.ACTION] = torch.zeros(1, 4)
        td = env.step(td)["next"]
    fz = td[keys.UNTARED_WRENCH][0, 2].item()
    assert fz == pytest.approx(-weight, rel=0.05)
    assert torch.linalg.vector_norm(td[keys.MEASUREMENT][0, keys.FORCE]).item() < 0.05 * weight


def test_rest_strain_small():
    env = DressingEnv(DressingConfig(scenario="full_arm"), batch_size=1)
    env.reset()
    assert env.edge_strain().abs().quantile(0.99).item() < 0.05


# --- 3, 4: full-arm start, straight along +X ---------------------------------------------------
@pytest.fixture(scope="module")
def full_arm_straight():
    env = DressingEnv(DressingConfig(scenario="full_arm", velocity_noise=0.0), batch_size=1)
    return env, run(env, straight(), 900)


def test_full_arm_straight_low_force_then_caught_at_elbow(full_arm_straight):
    env, log = full_arm_straight
    arm = env.participants[0]
    elbow_x = float(arm.joints()["elbow"][0])
    x = log["pos"][:, 0, 0]
    over_fist_and_forearm = x < elbow_x - arm.elbow_radius - 0.03
    assert over_fist_and_forearm.sum() > 300  # the pull really covered fist and forearm
    assert log["force"][over_fist_and_forearm, 0].max().item() < 3.0
    assert bool(log["safety"][-1, 0]), "the sleeve should catch at the elbow"
    assert log["force"][-1, 0].item() > 10.0
    # The catch starts at the elbow: the gripper (the rim's top) passes above the upper arm
    # while the rim's lower part hooks behind it, and the finite stiffness of the solve lets it
    # go on a little before the force reaches the stop.
    catch_x = x[log["force"][:, 0] > 3.0][0].item()
    assert elbow_x - 0.1 < catch_x < elbow_x + 0.15
    stop_x = x[~torch.isnan(x)][-1].item()
    assert catch_x < stop_x < elbow_x + 0.2
    assert not bool(log["success"][-1, 0])
    # The arm went into the sleeve once the opening passed the fist.
    assert bool(log["inside"][over_fist_and_forearm, 0][-1])


def test_full_arm_start_clears_the_largest_fist_and_catches_at_the_elbow():
    """The full_arm start is set per arm so that the bottom seam passes under the fist: with the
    largest fist of the range, jittered +-1 cm as in Table I, a straight pull carries little
    force over fist and forearm and is stopped at the elbow, not caught on the fist (with the
    paper's "10 cm above the fist" start it was caught there in 12 of 40 validation trials)."""
    big = Anthropometry(**{k: high for k, (_, high) in ANTHROPOMETRY_RANGES.items()})
    cfg = DressingConfig(scenario="full_arm", velocity_noise=0.0, pose_jitter=0.01)
    env = DressingEnv(cfg, batch_size=3, seed=1)
    env.set_participants([big] * 3)
    log = run(env, straight(), 900)
    elbow_x = float(big.joints()["elbow"][0])
    x = log["pos"][:, :, 0]
    over_fist_and_forearm = x < elbow_x - big.elbow_radius - 0.03
    assert over_fist_and_forearm.sum(0).min() > 300  # every pull covered fist and forearm
    assert log["force"][over_fist_and_forearm].max().item() < 3.0
    fist_load = log["fmap"][..., keys.TAXELS_FIST].sum(-1)
    assert fist_load[over_fist_and_forearm].max().item() < 3.0
    assert log["safety"].any(0).all(), "every pull should be stopped at the elbow"
    stop_x = torch.stack([x[~x[:, b].isnan(), b][-1] for b in range(3)])
    assert (stop_x > elbow_x).all() and (stop_x < elbow_x + 0.2).all()


def test_full_arm_straight_strain_bounded_while_aligned(full_arm_straight):
    _, log = full_arm_straight
    aligned = log["force"][:, 0] < 3.0
    assert log["strain"][aligned, 0].abs().quantile(0.99).item() < 0.10


def test_full_arm_straight_strain_p99_under_3_percent_up_to_the_stop(full_arm_straight):
    """Issue 10's p99 bound, loaded at the elbow: every step up to the 10 N stop."""
    _, log = full_arm_straight
    stop = int((~log["force"][:, 0].isnan()).sum()) - 1
    assert bool(log["safety"][stop, 0]), "no stop: the pull never loaded the sleeve"
    assert log["strain"][: stop + 1, 0].quantile(0.99, dim=-1).max().item() <= 0.03


def test_full_arm_straight_strain_max_under_10_percent_up_to_the_stop(full_arm_straight):
    _, log = full_arm_straight
    stop = int((~log["force"][:, 0].isnan()).sum()) - 1
    assert log["strain"][: stop + 1, 0].max().item() <= 0.10


def test_the_grasp_sweeps_relieve_the_seam_at_the_pinch(full_arm_straight):
    """Where the whole load funnels into the pinch one sweep per substep leaves the largest
    residual; the default's two extra sweeps there (SolverConfig.grasp_sweeps) take the elbow
    pull's most stretched edge from ~7.4 % to ~4.5 % (docs/log/results-2026-12.md, thirteenth
    session)."""
    base = DressingConfig(scenario="full_arm", velocity_noise=0.0)
    assert base.solver.grasp_sweeps == 2
    one_sweep = dataclasses.replace(base, solver=dataclasses.replace(base.solver, grasp_sweeps=0))
    log = run(DressingEnv(one_sweep, batch_size=1), straight(), 900)
    _, default = full_arm_straight
    worst = []
    for trial in (log, default):
        stop = int((~trial["force"][:, 0].isnan()).sum()) - 1
        assert bool(trial["safety"][stop, 0])  # both reach the elbow's 10 N stop
        worst.append(trial["strain"][: stop + 1, 0].max().item())
    assert worst[1] < 0.7 * worst[0]


def test_no_vertex_inside_the_arm(full_arm_straight):
    env, log = full_arm_straight
    assert log["sdf"].min().item() > -env.config.solver.contact_thickness


def test_force_map_sees_the_elbow_catch(full_arm_straight):
    _, log = full_arm_straight
    final = log["fmap"][-1, 0]
    # The catch presses on the forearm/elbow and upper-arm taxels. The woven sleeve no longer
    # stretches along the forearm, so its far end still lies on the fist (and friction holds
    # it there), but that is the smaller load.
    arm_load = final[keys.TAXELS_FOREARM].sum() + final[keys.TAXELS_UPPER_ARM].sum()
    assert arm_load > 5.0
    assert final[keys.TAXELS_FIST].sum() < arm_load


# --- 6: the catch scenario ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def catch_runs():
    """Env 0 goes straight; env 1 starts lowering toward the forearm 8 cm before the fist."""
    env = DressingEnv(DressingConfig(scenario="catch", velocity_noise=0.0), batch_size=2)
    front = -env.config.participant.fist_radius

    def policy(t: int, e: DressingEnv) -> torch.Tensor:
        a = straight()(t, e)
        a[1, 2] = -0.1 if e._pos[1, 0] >= front - 0.08 and e._pos[1, 2] > 0.11 else 0.0
        return a

    return env, run(env, policy, 900)


def test_catch_straight_catches_on_the_fist(catch_runs):
    env, log = catch_runs
    arm = env.participants[0]
    x = log["pos"][:, 0, 0]
    stop = int((~torch.isnan(x)).sum()) - 1
    assert bool(log["safety"][stop, 0])
    # The rim's bottom hooked the fist: the opening never got past it (where the arm's axis
    # pierces it, that is still on the fist), and the fist carries most of the arm's load when
    # the stop fires (the rim tilts back, so the gripper at the rim's top is past the fist by
    # then, but far from the elbow).
    assert log["progress"][: stop + 1, 0].max() < 2 * arm.fist_radius
    fmap = log["fmap"][stop, 0]
    assert fmap[keys.TAXELS_FIST].sum() > 0.8 * fmap.sum()
    assert x[stop].item() < float(arm.joints()["elbow"][0]) - 0.05
    assert not bool(log["success"][:, 0].any())


def test_catch_lowered_in_time_passes(catch_runs):
    _, log = catch_runs
    assert not bool(log["safety"][:, 1].any())
    assert bool(log["success"][:, 1].any())
    assert bool(log["inside"][log["success"][:, 1], 1].all())  # success needs the arm inside
    assert nanmax(log["force"][:, 1]) < 10.0


# --- 7: a miss is not success --------------------------------------------------------------------
def test_miss_is_reported_as_arm_not_in_sleeve():
    env = DressingEnv(DressingConfig(scenario="full_arm", velocity_noise=0.0), batch_size=1)

    def policy(t: int, e: DressingEnv) -> torch.Tensor:
        # Sidestep 25 cm toward -Y, then pull along the forearm beside it.
        return (
            torch.tensor([[0.0, -0.25, 0.0, 0.0]])
            if t < 100
            else torch.tensor([[SPEED * 2, 0.0, 0.0, 0.0]])
        )

    log = run(env, policy, 260)
    assert log["pos"][-1, 0, 0].item() > 0.1  # the gripper went well past the fist
    assert not bool(log["inside"].any())
    assert not bool(log["success"].any())
    assert nanmax(log["force"]) < 3.0  # low force: force alone cannot tell


# --- 8: bad input, divergence --------------------------------------------------------------------
@pytest.fixture(scope="module")
def env2():
    return DressingEnv(DressingConfig(scenario="random"), batch_size=2, seed=3)


@pytest.mark.parametrize("bad", [torch.zeros(2, 3), torch.zeros(4), torch.zeros(3, 4)])
def test_wrong_action_shape_raises(env2, bad):
    td = env2.reset()
    td[keys.ACTION] = torch.zeros(2, 4)
    td = td.clone(False).exclude(keys.ACTION)
    with pytest.raises(ValueError, match="shape"):
        env2._validate_action(bad)


@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_non_finite_action_raises(env2, value):
    td = env2.reset()
    td[keys.ACTION] = torch.tensor([[0.1, 0.0, 0.0, 0.0], [value, 0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="NaN or inf"):
        env2.step(td)


def test_out_of_range_action_is_clipped(env2):
    td = env2.reset()
    td[keys.ACTION] = torch.tensor([[5.0, -5.0, 0.0, 1.0], [0.0, 0.0, 0.0, -1.0]])
    nxt = env2.step(td)["next"]
    vel = nxt[keys.MEASUREMENT][:, keys.VEL]
    noise = env2.config.velocity_noise
    assert vel[0, 0].item() == pytest.approx(0.25, abs=noise + 1e-6)
    assert vel[0, 1].item() == pytest.approx(-0.25, abs=noise + 1e-6)
    yaw = nxt[keys.MEASUREMENT][:, 6]
    assert yaw.tolist() == pytest.approx([0.02, -0.02], abs=1e-6)


def test_diverged_cloth_is_flagged_and_done(env2):
    td = env2.reset()
    env2._x[10, 1] = torch.nan  # corrupt env 1's cloth
    td[keys.ACTION] = torch.zeros(2, 4)
    nxt = env2.step(td)["next"]
    assert nxt[keys.SIM_ERROR][:, 0].tolist() == [False, True]
    assert nxt["done"][:, 0].tolist() == [False, True]
    assert torch.isfinite(nxt[keys.MEASUREMENT]).all()
    td = env2.reset()
    env2._v[:, 0] = 100.0  # env 0's cloth flung at 100 m/s: the speed test trips
    nxt = env2.step(td.set(keys.ACTION, torch.zeros(2, 4)))["next"]
    assert nxt[keys.SIM_ERROR][:, 0].tolist() == [True, False]


# --- TorchRL contract -----------------------------------------------------------------------------
def test_check_env_specs(env2):
    check_env_specs(env2, seed=0)


def test_partial_reset_keeps_other_envs_running(env2):
    td = env2.reset()
    for _ in range(5):
        td[keys.ACTION] = torch.tensor([[0.1, 0.0, 0.0, 0.0]] * 2)
        td = env2.step(td)["next"]
    before = env2._pos.clone()
    out = env2.reset(TensorDict({"_reset": torch.tensor([[True], [False]])}, batch_size=[2]))
    assert torch.equal(env2._pos[1], before[1])
    assert not torch.equal(env2._pos[0], before[0])
    assert torch.equal(out[keys.MEASUREMENT][0, keys.POS], env2._pos[0])


@pytest.mark.parametrize("batch_size", [2, [2], (2,), torch.Size([2])])
def test_batch_size_is_anything_torch_size_accepts(batch_size):
    env = DressingEnv(DressingConfig(scenario="catch"), batch_size=batch_size)
    assert env.batch_size == torch.Size([2])
    assert env.reset()[keys.MEASUREMENT].shape == (2, keys.MEAS_DIM)


@pytest.mark.parametrize("batch_size", [0, [2, 3], ()])
def test_batch_size_must_be_one_positive_dim(batch_size):
    with pytest.raises(ValueError, match="batch_size must be one dimension"):
        DressingEnv(DressingConfig(scenario="catch"), batch_size=batch_size)


def test_a_registered_scenario_runs_without_editing_the_env():
    class EndAtOnce(Scenario):
        """Starts where ``catch`` does; every step is a success and ends the trial."""

        def start_position(self, arm, rim_drop, generator):
            return get_scenario("catch").start_position(arm, rim_drop, generator)

        def evaluate(self, flags):
            return torch.ones_like(flags.safety_stop), torch.ones_like(flags.safety_stop)

    register_scenario("end_at_once", EndAtOnce())
    env = DressingEnv(DressingConfig(scenario="end_at_once"), batch_size=2)
    catch = DressingEnv(DressingConfig(scenario="catch"), batch_size=2)
    td = env.reset()
    assert torch.equal(td[keys.MEASUREMENT], catch.reset()[keys.MEASUREMENT])
    td[keys.ACTION] = torch.zeros(2, 4)
    out = env.step(td)["next"]
    assert out[keys.SUCCESS].all() and out["terminated"].all()
    with pytest.raises(ValueError, match="unknown scenario 'nope'"):
        DressingConfig(scenario="nope")


def test_seed_reproduces_trajectories():
    def rollout(seed: int) -> torch.Tensor:
        env = DressingEnv(
            DressingConfig(scenario="random", randomize_participant=True), batch_size=2, seed=seed
        )
        return env.rollout(15, break_when_any_done=False)[keys.MEASUREMENT]

    torch.manual_seed(0)
    a = rollout(7)
    torch.manual_seed(0)
    b = rollout(7)
    torch.manual_seed(0)
    c = rollout(8)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_runs_in_torchrl_collectors():
    from torchrl.collectors import Collector, MultiSyncCollector

    def make() -> DressingEnv:
        return DressingEnv(DressingConfig(scenario="random"), batch_size=2, seed=1)

    collector = Collector(make, policy=None, frames_per_batch=8, total_frames=16)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2 and batches[0][keys.MEASUREMENT].shape[-1] == keys.MEAS_DIM
    multi = MultiSyncCollector([make, make], policy=None, frames_per_batch=8, total_frames=8)
    out = next(iter(multi))
    multi.shutdown()
    assert out["next", keys.FORCE_MAP].shape[-1] == keys.N_TAXELS


def test_unknown_config_key_raises():
    with pytest.raises(ValueError, match="unknown env config key 'bogus'"):
        DressingConfig.from_dict({"bogus": 1})
    with pytest.raises(ValueError, match="env.garment"):
        DressingConfig.from_dict({"garment": {"radius": 1}})


def test_start_offset_moves_the_start_and_nothing_else():
    """``start_offset`` shifts the scenario's start (the catch's seam aimed lower on the fist);
    the fist stays where the listed arm has it. Bad offsets are named."""
    base = DressingEnv(DressingConfig(scenario="catch", velocity_noise=0.0), batch_size=1)
    lowered = DressingEnv(
        DressingConfig(scenario="catch", velocity_noise=0.0, start_offset=(0.0, 0.0, -0.03)),
        batch_size=1,
    )
    moved = lowered.reset()[keys.MEASUREMENT][0, :3] - base.reset()[keys.MEASUREMENT][0, :3]
    assert torch.allclose(moved, torch.tensor([0.0, 0.0, -0.03]), atol=1e-6)
    assert lowered.participants[0] == base.participants[0]
    for bad in [(0.0, 0.0, 0.2), (0.0, float("nan"), 0.0), (0.0, 0.0)]:
        with pytest.raises(ValueError, match="start_offset"):
            DressingConfig(start_offset=bad)


# --- 5: the task is physically solvable --------------------------------------------------------
@pytest.mark.xfail(
    strict=True,
    reason="issue 10: on the woven (stiff) sleeve the hand-written path passes the elbow, then "
    "binds there on the way up the upper arm (10 N at y = 0.13 m); the path must be re-derived",
)
def test_scripted_path_dresses_the_full_arm():
    from hmpc.mpc.policy import StepController
    from hmpc.mpc.scripted import ScriptedDresser

    env = DressingEnv(DressingConfig(scenario="full_arm", velocity_noise=0.0), batch_size=1)
    elbow_x = torch.tensor([float(env.participants[0].joints()["elbow"][0])])
    policy = StepController(ScriptedDresser(elbow_x))
    log = run(env, lambda t, e: policy.step(e._obs[keys.MEASUREMENT]), 1500)
    assert not bool(log["safety"].any())
    assert nanmax(log["force"]) < 10.0
    assert bool(log["success"][-1, 0]), "the seam should pass the elbow"
    arm = env.participants[0]
    assert log["progress"][-1, 0].item() > arm.elbow_arc_length() + arm.elbow_radius


def test_the_held_seam_driven_into_the_arm_is_a_gripper_collision_not_a_divergence():
    """Pinned seam vertices move rigidly with the gripper and never collide, so the arm would
    feel none of their push: once one is inside the arm the trial has a gripper collision,
    and pushing on 2.5 cm deeper, past the solver's divergence depth, is never a sim error.
    Checked on a wide hold (eleven pinned vertices, an arc 21 cm across, docs/catch_design.md)
    pushed sideways into the forearm while the gripper itself stays 10+ cm away."""
    from hmpc.envs.dressing.env import HOLD_CLEARANCE
    from hmpc.keys import GRIPPER_COLLISION

    wide = GarmentConfig(grasp_half_width=5, grasp_pad_stiffness=100.0)
    env = DressingEnv(
        DressingConfig(scenario="full_arm", velocity_noise=0.0, garment=wide), batch_size=1
    )
    arm = env.participants[0]
    # Beside the forearm's middle, the held arc's end 2 cm off its side; then sideways into it.
    mid = arm.fist_center[0] + 0.5 * arm.forearm_length
    env.set_start_positions(torch.tensor([[mid, 0.17, 0.08]]))
    td = env.reset()
    held = env.mesh.grasp[: env.mesh.n_pinned]
    depths, collided = [], []
    for _ in range(100):
        td[keys.ACTION] = torch.tensor([[0.0, -0.05, 0.0, 0.0]])
        td = env.step(td)["next"]
        assert float(td[keys.ARM_CLEARANCE]) > 0.1 and not bool(td[keys.SIM_ERROR])
        depths.append(float(env.arm_signed_distance()[0, held].min()))
        assert float(td[keys.HELD_CLEARANCE]) == pytest.approx(depths[-1], abs=1e-6)
        collided.append(bool(td[GRIPPER_COLLISION][0, 0]))
    assert collided == [d < HOLD_CLEARANCE for d in depths]
    assert depths[0] > 0.01 and depths[-1] < -0.025
    assert bool(td["terminated"][0, 0])


def test_gripper_driven_into_the_arm_ends_the_trial():
    from hmpc.keys import GRIPPER_COLLISION

    env = DressingEnv(DressingConfig(scenario="full_arm", velocity_noise=0.0), batch_size=1)

    # Straight down onto the forearm from above the wrist.
    def policy(t: int, e: DressingEnv) -> torch.Tensor:
        return (
            torch.tensor([[0.25, 0.0, 0.0, 0.0]])
            if e._pos[0, 0] < 0.1
            else torch.tensor([[0.0, 0.0, -0.25, 0.0]])
        )

    td = env.reset()
    for _ in range(300):
        td[keys.ACTION] = policy(0, env)
        td = env.step(td)["next"]
        if td["done"].any():
            break
    assert bool(td[GRIPPER_COLLISION][0, 0]) and bool(td["terminated"][0, 0])
    assert not bool(td[keys.SUCCESS][0, 0])


def test_random_starts_keep_the_sleeve_clear_of_the_arm():
    env = DressingEnv(
        DressingConfig(scenario="random", randomize_participant=True, pose_jitter=0.01),
        batch_size=16,
        seed=5,
    )
    env.reset()
    assert env.arm_signed_distance().min().item() > 2 * env.config.solver.contact_thickness


def test_state_round_trip_clones_a_trial():
    cfg = DressingConfig(scenario="random", randomize_participant=True, velocity_noise=0.0)
    a = DressingEnv(cfg, batch_size=2, seed=11)
    td = a.reset()
    push = torch.tensor([[0.1, 0.02, -0.03, 0.01], [0.08, -0.05, 0.0, -0.01]])
    for _ in range(15):
        td[keys.ACTION] = push
        td = a.step(td)["next"]
    b = DressingEnv(cfg, batch_size=2, seed=99)
    b.reset()
    b.set_state(a.get_state(), list(a.participants))
    assert b.participants == a.participants
    ta, tb = td.clone(), td.clone()
    for _ in range(10):
        ta[keys.ACTION], tb[keys.ACTION] = push, push
        ta, tb = a.step(ta)["next"], b.step(tb)["next"]
        assert torch.equal(ta[keys.MEASUREMENT], tb[keys.MEASUREMENT])
        assert torch.equal(ta[keys.FORCE_MAP], tb[keys.FORCE_MAP])
    with pytest.raises(ValueError, match="batch size"):
        b.set_state(a.get_state()[:1], list(a.participants))


def test_set_participants_rereads_only_the_changed_arms_and_matches_a_fresh_env():
    """An oracle loads 28 clones per decision with the same arms: only a changed arm is
    rebuilt, and the colliders and taxels the solver sees are those of an env built with the
    new arms from the start."""
    from hmpc.envs.dressing.anthropometry import Anthropometry

    arms = [Anthropometry(), Anthropometry(fist_radius=0.05, forearm_length=0.3)]
    env = DressingEnv(DressingConfig(), batch_size=2, seed=0)
    env.set_participants(arms)
    rebuilt = []
    for scene in env.scenes:
        build = scene.build_arm
        scene.build_arm = lambda arm, build=build: (rebuilt.append(arm), build(arm))
    moved = Anthropometry(fist_center=(0.01, 0.0, -0.01))
    env.set_participants([arms[0], moved])
    assert rebuilt == [moved]
    fresh = DressingEnv(DressingConfig(), batch_size=2, seed=0)
    fresh.set_participants([arms[0], moved])
    for name in ("a", "b", "radius"):
        assert torch.equal(getattr(env._colliders, name), getattr(fresh._colliders, name))
    assert torch.equal(env._taxels, fresh._taxels)
    assert torch.equal(env._elbow_x, fresh._elbow_x)
