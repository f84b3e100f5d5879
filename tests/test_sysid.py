"""System identification: parameter space, recipes, converter, the recording's noise model,
replay, the CMA-ES loop, resume, the held-out measure and the profiles."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from tensordict import TensorDict

from hmpc import keys
from hmpc.cli import main
from hmpc.config import UserError, load_recipe
from hmpc.envs import DressingConfig, DressingEnv
from hmpc.envs.dressing.garment import GarmentConfig
from hmpc.sysid import fit as fit_module
from hmpc.sysid.convert import COLUMNS, convert_log, read_log, resample
from hmpc.sysid.params import Parameter, ParameterSpace
from hmpc.sysid.record import SensorNoise, record, scripted_actions
from hmpc.sysid.replay import (
    channel_errors,
    load_trials,
    make_replay_env,
    replay,
    synthetic_nll,
)

ROOT = Path(__file__).parents[1]
SPACE = {
    "friction": {"low": 0.2, "high": 1.2, "scale": "linear", "mode": "absolute"},
    "stretch_stiffness": {"low": 0.2, "high": 5.0, "scale": "log", "mode": "factor"},
}
NO_FT_NOISE = {"force": 0.0, "torque": 0.0, "drift": {"force": 0.0, "torque": 0.0}}


# --- parameters ------------------------------------------------------------------------------
def test_scales_map_the_unit_cube_onto_the_bounds():
    lin, log = Parameter("friction", 0.2, 1.2), Parameter("damping", 0.5, 8.0, "log", "factor")
    assert lin.to_value(0.0) == pytest.approx(0.2) and lin.to_value(1.0) == pytest.approx(1.2)
    assert log.to_value(0.5) == pytest.approx(2.0)  # the geometric midpoint
    assert log.to_value(-1.0) == pytest.approx(0.5) and log.to_value(3.0) == pytest.approx(8.0)
    for u in (0.0, 0.3, 1.0):
        assert lin.to_unit(lin.to_value(u)) == pytest.approx(u)
        assert log.to_unit(log.to_value(u)) == pytest.approx(u)


def test_factor_and_absolute_modes_set_garment_fields():
    space = ParameterSpace.from_config(SPACE)
    base = GarmentConfig()
    garment = space.garment(base, {"friction": 0.5, "stretch_stiffness": 0.5})
    assert garment.friction == 0.5
    assert garment.stretch_stiffness == pytest.approx(0.5 * base.stretch_stiffness)
    assert garment.damping == base.damping  # not fitted: untouched
    values = space.values_of(garment, base)
    assert values == pytest.approx({"friction": 0.5, "stretch_stiffness": 0.5})


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ({"n_rings": {"low": 1, "high": 2}}, "not a garment material field"),
        ({"friction": {"low": 0.2, "high": 1.0, "scale": "cubic"}}, "scale must be one of"),
        ({"friction": {"low": 0.2, "high": 1.0, "mode": "offset"}}, "mode must be one of"),
        ({"damping": {"low": 0.0, "high": 1.0, "scale": "log"}}, "log scale needs low > 0"),
        ({"friction": {"low": 1.0, "high": 0.5}}, "low < high"),
        ({"friction": {"low": 0.1}}, "needs low and high"),
        ({"friction": {"low": 0.1, "high": 1.0, "step": 2}}, "unknown key"),
        ({}, "at least one parameter"),
    ],
)
def test_bad_parameters_name_the_problem(spec, message):
    with pytest.raises(UserError, match=message):
        ParameterSpace.from_config(spec)


# --- recipes ---------------------------------------------------------------------------------
def _recipe(tmp_path: Path, **changes) -> dict:
    recipe = load_recipe(ROOT / "recipes" / "sysid.yaml")
    recipe.update(out_dir=str(tmp_path / "out"), progress=False, wandb={"mode": "disabled"})
    recipe.update(loss="mse", loss_window_s=0.01)  # what these tests were written for
    recipe.update(changes)
    return recipe


def test_shipped_recipes_are_valid(monkeypatch):
    monkeypatch.chdir(ROOT)
    fit_module.check_sysid_config(load_recipe("recipes/sysid.yaml"))
    from hmpc.sysid.record import check_record_config

    check_record_config(load_recipe("recipes/sysid_record.yaml"))
    check_record_config(load_recipe("recipes/sysid_record_noisy.yaml"))


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"populations": 8}, "unknown sysid key"),
        ({"population": 1}, "population must be an int >= 2"),
        ({"seed": 0}, "seed must be an int >= 1"),
        ({"sigma0": 2.0}, "sigma0 must lie in"),
        ({"weights": {"position": 1.0}}, "unknown channel 'position'"),
        ({"weights": {"force": 0.0}}, "at least one channel"),
        ({"env": {"velocity_noise": 0.001}}, "velocity_noise must be 0"),
        ({"env": {"velocity_noise": 0.0, "pose_jitter": 0.01}}, "draws nothing"),
        ({"wandb": {"mode": "cloud"}}, "wandb.mode"),
        ({"replay": "actions"}, "replay must be one of"),
        ({"loss_window_s": 0.015}, "loss_window_s must be a multiple of the 0.01 s step"),
        ({"loss_window_s": 0.0}, "loss_window_s must be a multiple"),
        ({"heldout_window_s": 0.333}, "heldout_window_s must be a multiple"),
        ({"profile": {"points": 1}}, "profile.points must be 0"),
        ({"profile": {"move": 1.5}}, r"profile.move must lie in \(0, 1\)"),
        ({"profile": {"rise": 0}}, "profile.rise must be a number > 0"),
        ({"profile": {"step": 0.1}}, "unknown sysid.profile key"),
        ({"chaos_ensemble": -1}, "chaos_ensemble must be an int >= 0"),
        ({"loss": "likelihood"}, "loss must be one of"),
        ({"loss_copies": 1}, "loss_copies must be an int >= 2"),
    ],
)
def test_bad_sysid_recipe_names_the_problem(tmp_path, changes, message):
    with pytest.raises(UserError, match=message):
        fit_module.check_sysid_config(_recipe(tmp_path, **changes))


def test_cli_reports_a_recipe_mistake_in_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    assert main(["sysid", "recipes/sysid.yaml", "--set", "population=1"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "population" in err
    assert main(["sysid-convert", str(tmp_path / "nope.csv"), "--out", str(tmp_path)]) == 2
    assert "log not found" in capsys.readouterr().err


def test_scripted_actions_check_segments():
    dirs = {"forward": [1.0, 0.0, 0.0]}
    actions = scripted_actions([["forward", 0.4], [[0.0, 0.0, 0.1, 0.0], 0.2]], dirs, 0.1)
    assert actions.shape == (60, 4) and actions[0, 0] == pytest.approx(0.1)
    with pytest.raises(UserError, match="multiple of"):
        scripted_actions([["forward", 0.25]], dirs, 0.1)
    with pytest.raises(UserError, match="unknown direction"):
        scripted_actions([["sideways", 0.2]], dirs, 0.1)


# --- the recording's sensor noise -----------------------------------------------------------
def test_white_ft_noise_has_zero_mean_and_the_recipes_std():
    noise = SensorNoise(force=0.05, torque=0.003, drift_force=0.0, drift_torque=0.0)
    clean = torch.randn(50, 400, keys.MEAS_DIM, generator=torch.Generator().manual_seed(1))
    noisy = noise.apply(clean, torch.Generator().manual_seed(0))
    for sl, std in ((keys.FORCE, 0.05), (keys.TORQUE, 0.003)):
        added = (noisy - clean)[..., sl]  # 60,000 samples: the std's own error is ~0.3 %
        assert abs(float(added.mean())) < 3 * std / math.sqrt(added.numel())
        assert float(added.std()) == pytest.approx(std, rel=0.02)
    untouched = [keys.POS, keys.VEL, keys.YAW]
    assert all(torch.equal(noisy[..., sl], clean[..., sl]) for sl in untouched)
    again = noise.apply(clean, torch.Generator().manual_seed(0))
    assert torch.equal(again, noisy)  # seeded: reproducible


def test_bias_drift_ramps_from_the_tare_and_stays_within_its_bound():
    noise = SensorNoise(force=0.0, torque=0.0, drift_force=0.1, drift_torque=0.004)
    bias = noise.apply(torch.zeros(2000, 20, keys.MEAS_DIM), torch.Generator().manual_seed(0))
    for sl, bound in ((keys.FORCE, 0.1), (keys.TORQUE, 0.004)):
        drift = bias[..., sl]
        assert float(drift[:, 0].abs().max()) == 0.0  # zero at the tare
        assert float(drift.abs().max()) <= bound * (1 + 1e-6)
        end = drift[:, -1]
        assert float(end.abs().max()) > 0.95 * bound  # the bound is used, not just respected
        assert abs(float(end.mean())) < 0.05 * bound  # no bias across trials
        ramp = torch.linspace(0, 1, 20)[None, :, None]
        torch.testing.assert_close(drift, ramp * end[:, None], atol=1e-7, rtol=0)  # slow: linear


@pytest.mark.parametrize(
    ("ft_noise", "message"),
    [
        ({"forces": 0.05}, r"unknown sysid-record.ft_noise key\(s\) \['forces'\]"),
        ({"force": -0.01}, "sysid-record.ft_noise.force must be a number >= 0"),
        ({"drift": {"force": "a lot"}}, "sysid-record.ft_noise.drift.force must be a number"),
        ({"drift": {"yaw": 0.1}}, "unknown sysid-record.ft_noise.drift key"),
        ({"drift": 0.1}, "ft_noise.drift must map"),
        (0.05, "sysid-record.ft_noise must map"),
    ],
)
def test_bad_ft_noise_names_the_key(ft_noise, message):
    with pytest.raises(UserError, match=message):
        SensorNoise.from_config(ft_noise)


def test_recipe_defaults_are_the_robots_noise():
    assert SensorNoise.from_config({}) == SensorNoise(0.05, 0.003, 0.1, 0.0)
    shipped = load_recipe(ROOT / "recipes" / "sysid_record.yaml")
    assert SensorNoise.from_config(shipped["ft_noise"]) == SensorNoise()
    # the PR2's +-0.8 mm/s: the env's own velocity noise, not a second model
    assert shipped["env"]["velocity_noise"] == DressingConfig().velocity_noise == 0.0008


# --- converter -------------------------------------------------------------------------------
def _robot_log(rate: float = 500.0, seconds: float = 0.8, trials: int = 2) -> dict:
    """A log at ``rate`` Hz of known smooth signals and piecewise-constant commands."""
    rows: dict[str, list] = {c: [] for c in (*COLUMNS, "trial")}
    for trial in range(trials):
        t = np.arange(0.0, seconds, 1.0 / rate)
        command = np.where(t < 0.4, 0.1, 0.05)
        signals = {
            "time": 100.0 + t,
            "x": 0.1 * t,
            "y": 0.01 * trial + 0 * t,
            "z": -0.02 * t,
            "yaw": 0.05 * t,
            "vx": command,
            "vy": 0 * t,
            "vz": -0.02 + 0 * t,
            "yaw_rate": 0.05 + 0 * t,
            "fx": 3.0 * t + trial,
            "fy": np.sin(t),
            "fz": -t,
            "tx": 0.1 * t,
            "ty": 0 * t,
            "tz": 0.2 * t,
            "trial": trial + 0 * t,
        }
        for c, v in signals.items():
            rows[c].extend(v.tolist())
    return {c: np.array(v) for c, v in rows.items()}


def test_converter_resamples_a_csv_log_to_100_hz(tmp_path):
    log = _robot_log()
    path = tmp_path / "robot.csv"
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(log)
        writer.writerows(zip(*log.values(), strict=True))
    summary = convert_log(path, tmp_path / "trials")
    trials = load_trials(tmp_path / "trials")
    assert summary["trials"] == 2 and summary["steps"] == 60  # 0.8 s -> 79 ticks -> 60
    meas, action = trials[keys.MEASUREMENT], trials[keys.ACTION]
    tick = torch.arange(60) * keys.CONTROL_DT
    torch.testing.assert_close(meas[1, :, 0], 0.1 * tick, atol=1e-5, rtol=0)
    torch.testing.assert_close(meas[1, :, 7], 3.0 * tick + 1, atol=1e-4, rtol=0)
    torch.testing.assert_close(meas[0, :, keys.YAW][:, 0], 0.05 * tick, atol=1e-5, rtol=0)
    # commands are held, not interpolated: the step at 0.4 s stays sharp
    assert action[0, 39, 0] == pytest.approx(0.1) and action[0, 40, 0] == pytest.approx(0.05)
    torch.testing.assert_close(meas[..., keys.VEL], action[..., :3])
    assert action[0, 0, 3] == pytest.approx(0.05 * keys.CONTROL_DT)
    with pytest.raises(UserError, match="already holds"):
        convert_log(path, tmp_path / "trials")


def test_converter_reads_npz_and_rejects_bad_logs(tmp_path):
    log = _robot_log(trials=1)
    np.savez(tmp_path / "robot.npz", **log)
    assert read_log(tmp_path / "robot.npz").keys() == log.keys()
    del log["fz"]
    np.savez(tmp_path / "bad.npz", **log)
    with pytest.raises(UserError, match=r"missing column\(s\) \['fz'\]"):
        read_log(tmp_path / "bad.npz")
    turned = _robot_log(trials=1)
    turned["yaw"] = turned["yaw"] + 0.5
    with pytest.raises(UserError, match="starts at yaw"):
        resample(turned)


# --- the env's start hook and the replay -----------------------------------------------------
def test_start_positions_override_the_scenario_start():
    env = DressingEnv(DressingConfig(scenario="catch", velocity_noise=0.0), batch_size=2)
    td = env.reset()
    drawn, seam = td[keys.MEASUREMENT][:, keys.POS].clone(), td[keys.SEAM_POSITION].clone()
    starts = drawn + torch.tensor([[0.0, 0.02, 0.0], [-0.03, 0.0, 0.01]])
    env.set_start_positions(starts)
    td = env.reset()
    torch.testing.assert_close(td[keys.MEASUREMENT][:, keys.POS], starts)
    torch.testing.assert_close(td[keys.SEAM_POSITION] - starts, seam - drawn)  # sleeve moved too
    env.set_start_positions(None)
    torch.testing.assert_close(env.reset()[keys.MEASUREMENT][:, keys.POS], drawn)
    with pytest.raises(ValueError, match="shape"):
        env.set_start_positions(torch.zeros(3, 3))


def _record_small(
    tmp_path: Path, garment: dict, noise: float = 0.0, ft_noise: dict = NO_FT_NOISE
) -> Path:
    recipe = {
        "out_dir": str(tmp_path / "data"),
        "seed": 0,
        "ft_noise": ft_noise,
        "env": {"scenario": "catch", "velocity_noise": noise, "garment": garment},
        "candidates": {"from": str(ROOT / "recipes" / "mpc.yaml")},
        "sets": {"fit": [{"start": "catch", "segments": [[[0.2, 0.0, 0.05, 0.0], 0.4]]}]},
    }
    record(recipe)
    return tmp_path / "data" / "fit"


def test_sensor_noise_lands_on_the_recording_only(tmp_path):
    hidden = {"areal_density": 0.24}
    clean = load_trials(_record_small(tmp_path / "clean", hidden))[keys.MEASUREMENT]
    path = _record_small(tmp_path / "noisy", hidden, ft_noise={})  # the recipe's defaults
    noisy = load_trials(path)[keys.MEASUREMENT]
    # The same simulated trial (the gripper's path untouched); only its F/T carries the noise.
    for sl in (keys.POS, keys.VEL, keys.YAW):
        assert torch.equal(noisy[..., sl], clean[..., sl])
    added = (noisy - clean)[..., keys.FORCE]
    assert 0.03 < float(added.std()) < 0.08  # 0.05 N white plus a drift of <= 0.1 N
    assert json.loads((path / "record.json").read_text())["ft_noise"]["force"] == 0.05


def test_windowed_errors_compare_force_levels_not_the_timing_of_each_slip():
    recorded = torch.zeros(1, 40, 13)
    recorded[0, 5, keys.FORCE] = 1.0  # a slip at step 5
    simulated = torch.zeros(2, 1, 40, 13)
    simulated[0, 0, 6, keys.FORCE] = 1.0  # the same slip one step later
    simulated[1, 0, :, keys.FORCE] = 0.5  # no slip but a wrong level throughout
    per_step = channel_errors(simulated, recorded)["force"]
    windowed = channel_errors(simulated, recorded, window=20)["force"]
    # Per step the late slip scores 0.22 N, almost half the 0.5 N offset's error; over 0.2 s
    # windows it is the same force (0) and only the wrong level counts.
    assert per_step.tolist() == pytest.approx([math.sqrt(2 / 40), 0.5], abs=1e-3)
    assert windowed.tolist() == pytest.approx([0.0, math.sqrt((0.45**2 + 0.5**2) / 2)])
    with pytest.raises(ValueError, match="window must lie in"):
        channel_errors(simulated, recorded, window=41)


def test_the_fit_minimises_the_windowed_loss_but_reports_per_step_errors():
    class ShiftedReplayer(fit_module.Replayer):
        def __call__(self, garments, trials):
            simulated = trials[keys.MEASUREMENT].expand(len(garments), -1, -1, -1).clone()
            simulated[0] = simulated[0].roll(1, dims=1)  # garment 0: the same, a step late
            return simulated, torch.zeros(len(garments), trials.batch_size[0], dtype=torch.bool)

    t = torch.arange(40.0)
    measurement = torch.zeros(1, 40, 13)
    measurement[0, :, keys.FORCE] = torch.sin(t / 3)[:, None]
    trials = TensorDict({keys.MEASUREMENT: measurement}, batch_size=[1])
    config = DressingConfig(scenario="catch")
    per_step = ShiftedReplayer(config).score([GarmentConfig()] * 2, trials, {"force": 1.0})
    windowed = ShiftedReplayer(config, loss_window=20).score(
        [GarmentConfig()] * 2, trials, {"force": 1.0}
    )
    assert per_step["force_rmse"].tolist() == windowed["force_rmse"].tolist()  # per step
    assert per_step["loss"][0] == pytest.approx(per_step["force_rmse"][0] ** 2)
    assert windowed["loss"][0] < 0.1 * per_step["loss"][0] and windowed["loss"][1] == 0


def test_replay_reproduces_a_noise_free_recording_and_tells_garments_apart(tmp_path):
    hidden = {"areal_density": 0.24, "damping": 4.0}
    trials = load_trials(_record_small(tmp_path, hidden))
    env = make_replay_env(DressingConfig(scenario="catch"), batch=2)
    garments = [GarmentConfig(**hidden), GarmentConfig()]
    simulated, diverged = replay(env, garments, trials)
    assert simulated.shape == (2, 1, 40, 13) and not diverged.any()
    recorded = trials[keys.MEASUREMENT][0]
    torch.testing.assert_close(simulated[0, 0], recorded, atol=1e-5, rtol=0)
    difference = (simulated[1, 0, :, keys.FORCE] - recorded[:, keys.FORCE]).abs().max()
    assert difference > 1e-3  # the other garment's F/T differs


def test_the_synthetic_likelihood_is_the_gaussian_of_the_replays_mean_and_spread():
    # Two replays per garment, force x = 1 and 3 (garment 0) or 2 and 2.1 (garment 1), on a
    # recording at 2.5 N: mean 2 and 2.05, unbiased variance 2 and 0.005 (+ the recording's
    # floor, 0 for a constant one), per summary 0.5 ((r - mu)^2 / var + ln var).
    recorded = torch.zeros(1, 6, keys.MEAS_DIM)
    recorded[..., keys.FORCE] = 2.5
    simulated = recorded.expand(2, 2, 1, 6, keys.MEAS_DIM).clone()
    for g, (a, b) in enumerate(((1.0, 3.0), (2.0, 2.1))):
        simulated[g, 0, ..., keys.FORCE], simulated[g, 1, ..., keys.FORCE] = a, b
    nll = synthetic_nll(simulated, recorded, 3, {"force": 1.0, "torque": 0.0})
    for g, (mu, var) in enumerate(((2.0, 2.0), (2.05, 0.005))):
        assert nll[g] == pytest.approx(0.5 * ((2.5 - mu) ** 2 / var + math.log(var)), rel=1e-4)
    assert nll[0] < nll[1]  # the bunched replays miss the recording by 9 of their spreads
    # The floor: a recording of white noise (std 0.1) over 4-step windows adds 0.1^2 / 4.
    noise = torch.randn(1, 4000, keys.MEAS_DIM, generator=torch.Generator().manual_seed(0))
    noisy = 2.5 + 0.1 * noise
    same = noisy.expand(1, 2, 1, -1, -1)  # two identical replays: no spread of their own
    one = synthetic_nll(same, noisy, 4, {"force": 1.0})
    assert one[0] == pytest.approx(0.5 * math.log(0.01 / 4), abs=0.05)
    with pytest.raises(ValueError, match="at least 2 replays"):
        synthetic_nll(simulated[:, :1], recorded, 3, {"force": 1.0})
    with pytest.raises(ValueError, match=r"\(G, K, N, T, 13\)"):
        synthetic_nll(simulated[0], recorded, 3, {"force": 1.0})


def test_a_replayer_with_copies_scores_the_likelihood_of_nudged_replays(tmp_path):
    hidden = {"areal_density": 0.24, "damping": 4.0}
    trials = load_trials(_record_small(tmp_path, hidden))
    config = DressingConfig(scenario="catch")
    garments = [GarmentConfig(**hidden), GarmentConfig()]
    plain = fit_module.Replayer(config).score(garments, trials, {"force": 1.0})
    names = ["areal_density", "damping"]
    likely = fit_module.Replayer(config, copies=3, nudge=names, loss_window=5)
    scored = likely.score(garments, trials, {"force": 1.0})
    assert scored["loss"].shape == (2,) and not scored["diverged"].any()
    # The replays reported are the garments' own, bit for bit those of one replay each.
    assert torch.equal(scored["simulated"], plain["simulated"])
    assert scored["loss"][0] < scored["loss"][1]  # the hidden garment is the likelier
    assert likely.score(garments, trials, {"force": 1.0}, copies=0)["loss"].tolist() == [
        pytest.approx(v)
        for v in channel_errors(plain["simulated"], trials[keys.MEASUREMENT], 5)["force"]
        .pow(2)
        .tolist()
    ]
    with pytest.raises(ValueError, match="copies"):
        fit_module.Replayer(config, copies=1, nudge=names)


def test_path_replay_follows_a_recording_with_velocity_noise_where_the_commands_drift(tmp_path):
    # The robot's compliance moves the gripper off its commands; a replay of the commands
    # then misses the recorded path (and its F/T), a replay of the recorded path does not.
    hidden = {"areal_density": 0.24}
    trials = load_trials(_record_small(tmp_path, hidden, noise=0.002))
    env = make_replay_env(DressingConfig(scenario="catch"), batch=1)
    recorded = trials[keys.MEASUREMENT][0]
    errors = {}
    for mode in ("path", "command"):
        simulated, diverged = replay(env, [GarmentConfig(**hidden)], trials, mode)
        assert not diverged.any()
        errors[mode] = {
            c: (simulated[0, 0, :, sl] - recorded[:, sl]).abs().max().item()
            for c, sl in (("pos", keys.POS), ("force", keys.FORCE))
        }
    assert errors["path"]["pos"] < 1e-6 < 1e-4 < errors["command"]["pos"]
    assert errors["path"]["force"] < 1e-4
    assert errors["command"]["force"] > 10 * errors["path"]["force"]


# --- the CMA-ES loop, with a cheap stand-in for the simulator ----------------------------------
class QuadraticReplayer(fit_module.Replayer):
    """Scores garments by their squared distance to a target friction and stiffness (the
    replayer's settings kept, its simulator never built)."""

    def score(self, garments, trials, weights, copies=None):
        f = torch.tensor([g.friction for g in garments], dtype=torch.float64)
        s = torch.tensor([math.log(g.stretch_stiffness / 1e4) for g in garments])
        loss = (f - 0.6) ** 2 + s**2
        n, t = trials[keys.MEASUREMENT].shape[:2]
        return {
            "loss": loss,
            "force_rmse": loss.sqrt() + 1e-3,
            "torque_rmse": loss.sqrt() + 1e-3,
            "diverged": torch.zeros(len(garments), dtype=torch.bool),
            "simulated": torch.zeros(len(garments), n, t, keys.MEAS_DIM),
        }


@pytest.fixture()
def quadratic(tmp_path, monkeypatch):
    monkeypatch.setattr(fit_module, "Replayer", QuadraticReplayer)
    path = tmp_path / "trials"
    convert_log_dict(_robot_log(trials=1), path)
    (path / "record.json").write_text(
        json.dumps({"garment": {"friction": 0.6, "stretch_stiffness": 1e4}})
    )
    return path


def convert_log_dict(log: dict, out: Path) -> None:
    resample(log).memmap(out / "chunk_00000")


def _small_recipe(tmp_path: Path, trials: Path, out: str, generations: int) -> dict:
    return _recipe(
        tmp_path,
        out_dir=str(tmp_path / out),
        trials=str(trials),
        heldout=None,
        generations=generations,
        population=6,
        parameters=SPACE,
        landscape_points=3,
    )


def test_cma_es_finds_the_minimum_and_writes_its_outputs(tmp_path, quadratic):
    report = fit_module.run_sysid(_small_recipe(tmp_path, quadratic, "run", 25))
    out = tmp_path / "run"
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [r["generation"] for r in log] == list(range(1, 26))
    assert log[-1]["best_ever"] < log[0]["best"]
    assert len(log[0]["losses"]) == 6 and set(log[0]["parameters"][0]) == set(SPACE)
    assert report["recovery"]["relative_error"]["friction"] < 0.05
    assert report["recovery"]["relative_error"]["stretch_stiffness"] < 0.05
    # A smooth loss scores the truth moved by one part in a million as the truth itself.
    nudged = report["parameters"]["truth_nudged"]
    assert nudged["friction"] == pytest.approx(0.6 * (1 + 1e-6), rel=1e-9)
    ratios = report["recovery"]
    for channel in ("force", "torque"):
        assert ratios["rmse_ratio_to_nudged_truth"][channel] == pytest.approx(
            ratios["rmse_ratio"][channel], rel=1e-2
        )
    fragment = yaml.safe_load((out / "fitted_env.yaml").read_text())
    config = DressingConfig.from_dict(fragment["env"])  # loadable as an env override
    assert config.garment.friction == pytest.approx(report["parameters"]["fitted"]["friction"])
    assert len(report["landscape"]["friction"]["loss"]) == 3
    for name in ("loss_vs_generation.png", "ft_fit.png", "landscape.png", "state.pkl"):
        assert (out / name).stat().st_size > 0


def test_a_fit_on_the_noisy_likelihood_reports_cma_es_mean_not_its_luckiest_draw(
    tmp_path, quadratic
):
    recipe = _small_recipe(tmp_path, quadratic, "run", 8) | {"loss": "synthetic_likelihood"}
    report = fit_module.run_sysid(recipe)
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    for name, value in log[-1]["mean_parameters"].items():
        assert report["parameters"]["fitted"][name] == pytest.approx(value, rel=1e-9)
    assert report["parameters"]["fitted"] != log[-1]["best_parameters"]


def test_an_interrupted_fit_resumes_where_it_stopped(tmp_path, quadratic):
    fit_module.run_sysid(_small_recipe(tmp_path, quadratic, "straight", 6))
    fit_module.run_sysid(_small_recipe(tmp_path, quadratic, "resumed", 3))
    with (tmp_path / "resumed" / "log.jsonl").open("a") as f:  # a crash after the log line
        f.write(json.dumps({"generation": 4, "losses": []}) + "\n")
    fit_module.run_sysid(_small_recipe(tmp_path, quadratic, "resumed", 6))

    def losses(run: str) -> list:
        text = (tmp_path / run / "log.jsonl").read_text()
        return [json.loads(line)["losses"] for line in text.splitlines()]

    assert losses("resumed") == losses("straight")
    other = _small_recipe(tmp_path, quadratic, "resumed", 6) | {"sigma0": 0.3}
    with pytest.raises(UserError, match="another recipe"):
        fit_module.run_sysid(other)


# --- the held-out measure and the profiles, on a smooth synthetic loss -------------------------
class SmoothReplayer(QuadraticReplayer):
    """A noise floor and a smooth loss: ``FLOOR_LOSS + (friction - 0.6)^2 + WEAK *
    ln(stretch / 1e4)^2`` (stretch barely matters), and replays that are the recording plus a
    level ``FLOOR + |friction - 0.6|`` [N, N m] and a slip alternating +-``SLIP`` every step
    (windows of an even length cancel it)."""

    FLOOR_LOSS, WEAK, FLOOR, SLIP = 0.01, 1e-3, 0.02, 0.05

    def score(self, garments, trials, weights, copies=None):
        f = torch.tensor([g.friction for g in garments], dtype=torch.float64)
        s = torch.tensor([math.log(g.stretch_stiffness / 1e4) for g in garments])
        recorded = trials[keys.MEASUREMENT]
        t = recorded.shape[1]
        level = self.FLOOR + (f - 0.6).abs().float()
        slip = self.SLIP * torch.tensor([1.0, -1.0]).repeat(t // 2)
        simulated = recorded.expand(len(garments), -1, -1, -1).clone()
        simulated[..., 7:] += level[:, None, None, None] + slip[None, None, :, None]
        errors = channel_errors(simulated, recorded)
        return {
            "loss": self.FLOOR_LOSS + (f - 0.6) ** 2 + self.WEAK * s**2,
            **{f"{c}_rmse": e for c, e in errors.items()},
            "diverged": torch.zeros(len(garments), dtype=torch.bool),
            "simulated": simulated,
        }


def test_the_windowed_measure_scores_levels_against_the_noise_floor(
    tmp_path, quadratic, monkeypatch
):
    # The truth's replays miss the recording by the floor (0.02) and the slip (+-0.05): per
    # step sqrt(0.02^2 + 0.05^2), over 0.2 s windows the floor alone; a fit off by d in
    # friction adds d to the level.
    monkeypatch.setattr(fit_module, "Replayer", SmoothReplayer)
    recipe = _small_recipe(tmp_path, quadratic, "run", 12) | {"heldout_window_s": 0.2}
    report = fit_module.run_sysid(recipe)
    truth, fitted = report["fit"]["truth"], report["fit"]["fitted"]
    for c in ("force", "torque"):
        assert truth[f"{c}_rmse"] == pytest.approx(math.hypot(0.02, 0.05), rel=1e-5)
        assert truth[f"{c}_window_rmse"] == pytest.approx(0.02, rel=1e-5)
    offset = abs(report["parameters"]["fitted"]["friction"] - 0.6)
    assert fitted["force_window_rmse"] == pytest.approx(0.02 + offset, rel=1e-4)
    ratio = report["recovery"]["window_rmse_ratio"]["force"]
    assert ratio == pytest.approx((0.02 + offset) / 0.02, rel=1e-4)
    assert report["recovery"]["rmse_ratio_set"] == "fit" and report["heldout_window_s"] == 0.2
    # Only the parameter the loss pins down is required to be recovered.
    assert report["recovery"]["required"] == ["friction"]
    assert report["recovery"]["recovered"]["friction"] and report["recovery"]["met"]
    assert (tmp_path / "run" / "profile.png").stat().st_size > 0
    with pytest.raises(UserError, match="heldout_window_s 1.0 s is longer than the fit trials"):
        fit_module.run_sysid(recipe | {"heldout_window_s": 1.0, "out_dir": str(tmp_path / "x")})


class ChaoticReplayer(SmoothReplayer):
    """SmoothReplayer's replays plus a slip of ``CHAOS`` [N, N m] on every step for every garment
    but the exact truth (friction 0.6, stretch 1e4): a contact the parameters move chaotically,
    whose recording only the bit-exact truth replays."""

    CHAOS = 0.06

    def score(self, garments, trials, weights, copies=None):
        out = super().score(garments, trials, weights)
        exact = torch.tensor([g.friction == 0.6 and g.stretch_stiffness == 1e4 for g in garments])
        out["simulated"][~exact, ..., 7:] += self.CHAOS
        errors = channel_errors(out["simulated"], trials[keys.MEASUREMENT])
        return out | {f"{c}_rmse": e for c, e in errors.items()}


def test_the_chaos_floor_is_the_truths_error_under_a_nudge_no_measurement_sees(
    tmp_path, quadratic, monkeypatch
):
    # Over 0.2 s windows the exact truth misses by the floor (0.02) alone, any nudged copy of it
    # by 0.02 + 0.06, and a fit off by d in friction by 0.02 + d + 0.06.
    monkeypatch.setattr(fit_module, "Replayer", ChaoticReplayer)
    recipe = _small_recipe(tmp_path, quadratic, "run", 12) | {"heldout_window_s": 0.2}
    report = fit_module.run_sysid(recipe)
    offset = abs(report["parameters"]["fitted"]["friction"] - 0.6)
    truth = report["fit"]["truth"]
    assert truth["force_window_rmse"] == pytest.approx(0.02, rel=1e-5)
    ensemble = truth["chaos_ensemble"]
    assert ensemble["copies"] == 16 and ensemble["diverged"] == 0
    assert ensemble["force_window_rmse"]["mean"] == pytest.approx(0.08, rel=1e-4)
    assert ensemble["force_window_rmse"]["std"] < 1e-5  # the nudges themselves add ~1e-6
    fitted = report["fit"]["fitted"]["chaos_ensemble"]["force_window_rmse"]["mean"]
    assert fitted == pytest.approx(0.08 + offset, rel=1e-3)
    ratios = report["recovery"]
    assert ratios["window_rmse_ratio"]["force"] == pytest.approx((0.08 + offset) / 0.02, rel=1e-3)
    to_floor = ratios["window_rmse_ratio_to_chaos_floor"]["force"]
    assert to_floor == pytest.approx((0.08 + offset) / 0.08, rel=1e-3)
    assert to_floor < 1.2 < ratios["window_rmse_ratio"]["force"]
    assert (tmp_path / "run" / "chaos_floor.png").stat().st_size > 0
    # The profile's threshold: the optimum's nudged copies' losses (mean + 2 std) where higher.
    copies_loss = report["fit"]["fitted"]["chaos_ensemble"]["loss"]
    band = copies_loss["mean"] + 2 * copies_loss["std"]
    assert report["profile"]["chaos_band"] == pytest.approx(band)
    loss0 = report["fit"]["fitted"]["loss"]
    assert report["profile"]["threshold"] == pytest.approx(max(1.25 * loss0, band))
    # Without copies, neither the ensembles nor their ratios are reported.
    off = fit_module.run_sysid(recipe | {"chaos_ensemble": 0, "out_dir": str(tmp_path / "off")})
    assert "chaos_ensemble" not in off["fit"]["truth"]
    assert "window_rmse_ratio_to_chaos_floor" not in off["recovery"]


def test_the_profile_of_a_quadratic_has_its_minimum_at_the_optimum_and_its_curvature(quadratic):
    space = ParameterSpace.from_config(SPACE)
    replayer = SmoothReplayer(DressingConfig(scenario="catch"))
    trials = load_trials(quadratic)
    optimum = space.to_unit({"friction": 0.6, "stretch_stiffness": 0.5})  # 1e4 of the 2e4
    settings = {"points": 11, "move": 0.1, "rise": 0.25}
    out = fit_module.profiles(space, optimum, 0.01, settings, replayer, trials, {"force": 1.0})
    friction, stretch = out["friction"], out["stretch_stiffness"]
    assert friction["values"][0] == pytest.approx(0.2) and friction["values"][-1] == 1.2
    assert stretch["values"][5] == pytest.approx(1.0)  # a log scale: the geometric middle
    losses = friction["loss"] + friction["moved_loss"]
    assert min(losses) >= 0.01 and friction["optimum"] == pytest.approx(0.6)
    nearest = friction["values"][int(np.argmin(friction["loss"]))]
    assert nearest == pytest.approx(0.6)
    # 0.01 + (v - 0.6)^2 in x = v / 0.6: d2/dx2 = 2 * 0.6^2; 1e-3 ln(x)^2: ~2e-3 (not quadratic).
    assert friction["curvature"] == pytest.approx(2 * 0.36, rel=1e-6)
    assert stretch["curvature"] == pytest.approx(2e-3, rel=0.02)
    assert friction["rise"] == pytest.approx(0.36, rel=1e-6)
    assert friction["identifiable"] and not stretch["identifiable"]
    assert friction["interval"] == pytest.approx([0.6, 0.6])  # grid: steps of 0.1
    # Stretch: the whole range where 1e-3 ln(v / 0.5)^2 stays under 25 % of the floor.
    within = [v for v in stretch["values"] if 1e-3 * math.log(v / 0.5) ** 2 <= 0.0025]
    assert stretch["interval"] == pytest.approx([0.2, max(within)]) and max(within) > 1.8
    # A chaos band above the moves' losses (0.0136): the data no longer tell them from the optimum.
    for band, pinned_down in ((0.013, True), (0.014, False)):
        banded = fit_module.profiles(
            space, optimum, 0.01, settings, replayer, trials, {"force": 1.0}, band
        )["friction"]
        assert banded["identifiable"] is pinned_down
    assert banded["interval"] == pytest.approx([0.54, 0.66])


def test_a_profile_with_a_second_minimum_or_a_bound_at_the_optimum():
    grid = [(v, 0.01 + (v - 0.6) ** 2 * (v - 1.0) ** 2 * 100) for v in (0.2, 0.6, 1.0)]
    moved = [(0.54, 0.02), (0.66, 0.02)]
    second = fit_module.pinned(0.6, 0.01, grid, moved, move=0.1, rise=0.25)
    assert second["rise"] == pytest.approx(1.0) and not second["identifiable"]  # 1.0 scores 0.01
    assert second["interval"] == [0.6, 1.0]
    at_bound = fit_module.pinned(1.2, 0.01, [(1.0, 0.05)], [(1.08, 0.02), (1.2, 0.01)], 0.1, 0.25)
    assert at_bound["identifiable"] and at_bound["curvature"] is None
    assert at_bound["rise"] == pytest.approx(1.0)  # the move inside the bounds only


@pytest.mark.slow
def test_sysid_recovers_friction_from_contact(tmp_path):
    """A small real budget: friction alone, hidden at 0.5, from two contact trials."""
    recipe_path = ROOT / "recipes" / "sysid_record.yaml"
    rec = load_recipe(recipe_path)
    rec["out_dir"] = str(tmp_path / "data")
    rec["candidates"] = {"from": str(ROOT / "recipes" / "mpc.yaml")}
    rec["sets"] = {"fit": rec["sets"]["fit"][1:3]}
    rec["env"]["garment"] = {"friction": 0.5}
    # the conditions this test was written for: light white F/T noise only
    rec["ft_noise"] = {"force": 0.02, "torque": 0.002, "drift": {"force": 0.0, "torque": 0.0}}
    rec["env"]["velocity_noise"] = 0.0
    record(rec)
    recipe = _recipe(
        tmp_path,
        trials=str(tmp_path / "data" / "fit"),
        heldout=None,
        generations=8,
        population=6,
        parameters={"friction": SPACE["friction"]},
        landscape_points=0,
    )
    report = fit_module.run_sysid(recipe)
    assert report["fit"]["fitted"]["loss"] < report["fit"]["default"]["loss"]
    assert report["recovery"]["relative_error"]["friction"] < 0.1
