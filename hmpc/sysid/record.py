"""Recorded trials from the simulator itself, with a hidden garment: the recovery proof's data.

``hmpc sysid-record recipes/sysid_record.yaml`` plays scripted excitation trials (a start and
piecewise-constant actions) with the recipe's garment, as a robot would be driven for system
identification, and writes each set of trials (e.g. ``fit``, ``heldout``) as a recorded-trials
directory (`hmpc.sysid.replay`): ``out_dir/<set>/chunk_00000/`` plus ``record.json`` with the
hidden garment, so that a fit can be scored against the truth.

What a robot's log carries and the simulator does not model, so that a fit meets what it would
meet on the robot:

- the PR2's velocity noise, ``env.velocity_noise`` (uniform in +-0.8 mm/s per component and
  step by default; `hmpc.envs.DressingConfig`): the env's own model of the robot's compliance,
  which moves the gripper off its commands, so the recorded path is the executed one;
- F/T sensor noise (:class:`SensorNoise`, ``ft_noise``): white noise on every F/T sample and a
  slow per-trial bias drift, added to what is written as the recording and to nothing else (the
  simulated trial runs without it, and no fit reads it: ``record.json`` states it for a reader).

Excitation: a free pull in air makes F/T depend on mass and drag only, and the tare removes the
weight. Contact with the arm makes it depend on the rest: a sleeve caught at the fist loads the
fabric (stretch), one drawn over the fist or the forearm slides on the skin (friction) and hands
part of its weight to the arm (areal density). The shipped recipe mixes such trials.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

from hmpc import keys
from hmpc.config import UserError, check_keys, load_recipe
from hmpc.envs import DressingEnv
from hmpc.envs.dressing.scenarios import get_scenario
from hmpc.mpc.candidates import CandidateSet
from hmpc.runtime.rollout import env_config
from hmpc.sysid.replay import run_open_loop

RECORD_KEYS = {"out_dir", "seed", "device", "ft_noise", "env", "candidates", "sets"}
TRIAL_KEYS = {"start", "segments"}  # and optionally "offset"
FT_NOISE_KEYS = {"force", "torque", "drift"}
DRIFT_KEYS = {"force", "torque"}


@dataclass(frozen=True)
class SensorNoise:
    """F/T sensor noise on a simulated recording, per trial and axis (recipe ``ft_noise``).

    - ``force`` [N], ``torque`` [N m]: std of white noise on every 100 Hz sample (the defaults:
      an ATI-class sensor at 100 Hz);
    - ``drift_force`` [N], ``drift_torque`` [N m]: a bias that ramps linearly from 0 at the
      tare (row 0, where the robot zeroed the sensor) to a value drawn uniformly in
      +-``drift_*`` at the trial's last row: the slow thermal drift of a strain gauge, bounded
      by ``drift_*`` throughout (the default 0.1 N; no default for torque is measured, so 0).

    Example:
        >>> noise = SensorNoise(force=0.0, torque=0.0, drift_force=0.1)
        >>> noisy = noise.apply(torch.zeros(1, 5, keys.MEAS_DIM), torch.Generator().manual_seed(0))
        >>> bias = noisy[0, :, keys.FORCE]
        >>> bias[0].tolist(), bool(bias.abs().max() <= 0.1), bool(noisy[..., keys.POS].any())
        ([0.0, 0.0, 0.0], True, False)
    """

    force: float = 0.05
    torque: float = 0.003
    drift_force: float = 0.1
    drift_torque: float = 0.0

    @classmethod
    def from_config(cls, config: Any) -> SensorNoise:
        """``{force, torque, drift: {force, torque}}`` [N, N m], each optional (the defaults);
        :class:`UserError` naming a bad key or value."""
        where = "sysid-record.ft_noise"
        if not isinstance(config, Mapping):
            raise UserError(f"{where} must map force, torque and drift to stds [N, N m]")
        check_keys(config, FT_NOISE_KEYS, where)
        drift = config.get("drift", {})
        if not isinstance(drift, Mapping):
            raise UserError(f"{where}.drift must map force and torque to bounds [N, N m]")
        check_keys(drift, DRIFT_KEYS, f"{where}.drift")
        values = {
            "force": (config.get("force", cls.force), f"{where}.force"),
            "torque": (config.get("torque", cls.torque), f"{where}.torque"),
            "drift_force": (drift.get("force", cls.drift_force), f"{where}.drift.force"),
            "drift_torque": (drift.get("torque", cls.drift_torque), f"{where}.drift.torque"),
        }
        for value, key in values.values():
            if isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0:
                raise UserError(f"{key} must be a number >= 0, got {value!r}")
        return cls(**{name: float(value) for name, (value, _) in values.items()})

    def apply(self, measurement: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """A copy of (N, T, 13) measurements with the noise on their F/T (class doc); the
        other channels are returned untouched."""
        n, t = measurement.shape[:2]
        noisy = measurement.clone()
        ramp = torch.linspace(0.0, 1.0, t)[None, :, None]  # 0 at the tare, 1 at the last row
        for sl, std, bound in (
            (keys.FORCE, self.force, self.drift_force),
            (keys.TORQUE, self.torque, self.drift_torque),
        ):
            white = std * torch.randn(n, t, 3, generator=generator)
            end = bound * (2 * torch.rand(n, 1, 3, generator=generator) - 1)
            noisy[..., sl] += white + ramp * end
        return noisy


def scripted_actions(
    segments: Sequence[Sequence[Any]], directions: Mapping[str, Sequence[float]], speed: float
) -> torch.Tensor:
    """(T, 4) actions of ``[[action, seconds], ...]``: an action is a candidate direction's name
    (at ``speed``, yaw step 0) or a 4-vector; T is a multiple of 20 steps.

    Example:
        >>> scripted_actions([["up", 0.2], [[0.1, 0, 0, 0.01], 0.2]], {"up": [0, 0, 1]}, 0.1)[::20]
        tensor([[0.0000, 0.0000, 0.1000, 0.0000],
                [0.1000, 0.0000, 0.0000, 0.0100]])
    """
    rows = []
    for segment in segments:
        if not (isinstance(segment, Sequence) and len(segment) == 2):
            raise UserError(f"sysid-record: a segment is [action, seconds], got {segment!r}")
        action, seconds = segment
        if isinstance(action, str):
            if action not in directions:
                raise UserError(
                    f"sysid-record: unknown direction {action!r}; expected one of "
                    f"{sorted(directions)} or [vx, vy, vz, d_yaw]"
                )
            v = torch.tensor(directions[action], dtype=torch.float32)
            a = torch.cat([speed * v / torch.linalg.vector_norm(v), torch.zeros(1)])
        else:
            a = torch.tensor(action, dtype=torch.float32)
            if a.shape != (keys.ACTION_DIM,):
                raise UserError(f"sysid-record: an action vector has 4 entries, got {action!r}")
        steps = round(float(seconds) / keys.CONTROL_DT)
        if steps <= 0 or steps % keys.STEPS_PER_DECISION:
            raise UserError(
                f"sysid-record: segment of {seconds} s is not a positive multiple of "
                f"{keys.STEPS_PER_DECISION * keys.CONTROL_DT} s"
            )
        rows.append(a.expand(steps, keys.ACTION_DIM))
    if not rows:
        raise UserError("sysid-record: a trial needs at least one segment")
    return torch.cat(rows)


def check_record_config(cfg: dict[str, Any]) -> dict[str, Any]:
    cfg = load_recipe(cfg)
    check_keys(cfg, RECORD_KEYS, "sysid-record")
    if not isinstance(cfg.get("sets"), Mapping) or not cfg["sets"]:
        raise UserError("sysid-record.sets must map set names to lists of trials")
    for name, trials in cfg["sets"].items():
        if not isinstance(trials, list) or not trials:
            raise UserError(f"sysid-record.sets.{name} must be a non-empty list of trials")
        for trial in trials:
            if not isinstance(trial, Mapping) or not TRIAL_KEYS <= set(trial) <= TRIAL_KEYS | {
                "offset"
            }:
                raise UserError(
                    f"sysid-record.sets.{name}: a trial is {{start, segments[, offset]}}"
                )
    SensorNoise.from_config(cfg.get("ft_noise", {}))
    return cfg


def record(cfg: dict[str, Any]) -> dict[str, Any]:
    """Records every set of ``cfg['sets']``; returns ``{set: record.json contents}``."""
    cfg = check_record_config(cfg)
    config = env_config(cfg.get("env", {}), "sysid-record.env")
    try:
        CandidateSet.from_config(cfg["candidates"])  # the planner's rules, checked once
    except ValueError as err:
        raise UserError(f"sysid-record.candidates: {err}") from None
    directions, speed = cfg["candidates"]["directions"], float(cfg["candidates"]["speed"])
    noise = SensorNoise.from_config(cfg.get("ft_noise", {}))
    generator = torch.Generator().manual_seed(int(cfg["seed"]))
    report = {}
    for name, trials in cfg["sets"].items():
        actions = [scripted_actions(t["segments"], directions, speed) for t in trials]
        if len({len(a) for a in actions}) != 1:
            raise UserError(f"sysid-record.sets.{name}: every trial must last as long")
        env = DressingEnv(config, len(trials), device=cfg.get("device", "cpu"), seed=cfg["seed"])
        starts = torch.stack(
            [
                _start(env, b, t["start"], generator) + torch.tensor(t.get("offset", [0.0] * 3))
                for b, t in enumerate(trials)
            ]
        )
        simulated, fmap, error = run_open_loop(env, starts, torch.stack(actions))
        meas = noise.apply(simulated, generator)  # the recording only (module doc)
        data = TensorDict(
            {
                keys.MEASUREMENT: meas,
                keys.FORCE_MAP: fmap,
                keys.ACTION: torch.stack(actions),
                keys.VALID: ~error,
                keys.PARTICIPANT: torch.zeros(len(trials), dtype=torch.long),
            },
            batch_size=[len(trials)],
        )
        out = Path(cfg["out_dir"]) / name
        if out.exists():
            shutil.rmtree(out)
        data.memmap(out / "chunk_00000")
        force = torch.linalg.vector_norm(meas[..., keys.FORCE], dim=-1)
        report[name] = {
            "trials": len(trials),
            "steps": int(meas.shape[1]),
            "sim_errors": int(error.sum()),
            "max_force_N": [round(float(f), 3) for f in force.amax(1)],
            "garment": dataclasses.asdict(config.garment),
            "env": cfg.get("env", {}),
            "velocity_noise_m_s": config.velocity_noise,
            "ft_noise": dataclasses.asdict(noise),
        }
        (out / "record.json").write_text(json.dumps(report[name], indent=1))
    return report


def _start(env: DressingEnv, b: int, start: Any, generator: torch.Generator) -> torch.Tensor:
    """Env b's start: a scenario's (its name) or a position [x, y, z] in the torso frame."""
    if isinstance(start, str):
        try:
            scenario = get_scenario(start)
        except ValueError as err:
            raise UserError(f"sysid-record: start {err}") from None
        arm = env.participants[b]
        return scenario.start_position(arm, float(env.rim_drop[b]), generator).float()
    position = torch.tensor(start, dtype=torch.float32)
    if position.shape != (3,):
        raise UserError(f"sysid-record: a start is a scenario name or [x, y, z], got {start!r}")
    return position


__all__ = ["SensorNoise", "record", "scripted_actions"]
