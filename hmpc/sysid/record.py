"""Recorded trials from the simulator itself, with a hidden garment: the recovery proof's data.

``hmpc sysid-record recipes/sysid_record.yaml`` plays scripted excitation trials (a start and
piecewise-constant actions) with the recipe's garment, as a robot would be driven for system
identification, and writes each set of trials (e.g. ``fit``, ``heldout``) as a recorded-trials
directory (`hmpc.sysid.replay`): ``out_dir/<set>/chunk_00000/`` plus ``record.json`` with the
hidden garment, so that a fit can be scored against the truth. The env keeps its velocity noise
(the robot's compliance) and white F/T sensor noise is added to the recording.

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
    for channel in cfg.get("ft_noise", {}):
        if channel not in ("force", "torque"):
            raise UserError(f"sysid-record.ft_noise: unknown channel {channel!r}")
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
        meas, fmap, error = run_open_loop(env, starts, torch.stack(actions))
        for channel, std in cfg.get("ft_noise", {}).items():
            sl = keys.CHANNEL_GROUPS[channel]
            meas[..., sl] += float(std) * torch.randn(meas[..., sl].shape, generator=generator)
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
            "ft_noise": cfg.get("ft_noise", {}),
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


__all__ = ["record", "scripted_actions"]
