"""A robot's log (CSV or NPZ) to recorded trials at 100 Hz: ``hmpc sysid-convert LOG --out DIR``.

Columns (a CSV header row, or NPZ arrays of these names, each 1-D of one length):

========================  ==========  ========================================================
column                    unit        meaning
========================  ==========  ========================================================
time                      s           sample time, increasing within a trial
trial                     integer     optional: which trial a row belongs to (default: one)
x, y, z                   m           gripper position, torso frame (docs/simulator.md)
yaw                       rad         gripper yaw; a trial must start within 0.02 rad of 0
vx, vy, vz                m/s         commanded gripper velocity (the action)
yaw_rate                  rad/s       commanded yaw rate (the action's d_yaw is yaw_rate * dt)
fx, fy, fz, tx, ty, tz    N, N m      F/T, torso frame, tared with the gown hanging at rest
========================  ==========  ========================================================

Each trial is resampled to the env's 100 Hz from its first sample: positions, yaw and F/T
linearly, commands as held (the latest command at or before each tick). The measurement's
velocity is the held command (as the simulator reports it) and yaw is shifted to start at 0.
Trials are cut to the shortest one's length, a multiple of 20 steps.

Example:
    >>> import numpy as np, tempfile
    >>> t = np.arange(0, 0.5, 0.002)
    >>> log = {c: np.zeros_like(t) for c in COLUMNS}
    >>> log["time"], log["vx"], log["x"], log["fx"] = t, 0.1 + 0 * t, 0.1 * t, 2.0 * t
    >>> trials = resample(log)
    >>> tuple(trials["measurement"].shape), round(float(trials["measurement"][0, 10, 7]), 3)
    ((1, 40, 13), 0.2)
"""

from __future__ import annotations

import csv
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from hmpc import keys
from hmpc.config import UserError

COLUMNS = (
    "time",
    "x",
    "y",
    "z",
    "yaw",
    "vx",
    "vy",
    "vz",
    "yaw_rate",
    "fx",
    "fy",
    "fz",
    "tx",
    "ty",
    "tz",
)
TRIAL = "trial"
START_YAW_LIMIT = 0.02  # rad
INTERPOLATED = ("x", "y", "z", "yaw", "fx", "fy", "fz", "tx", "ty", "tz")
HELD = ("vx", "vy", "vz", "yaw_rate")


def read_log(path: str | Path) -> dict[str, np.ndarray]:
    """The columns of a CSV or NPZ log as float64 arrays; :class:`UserError` on a mistake."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"log not found: {path}")
    if path.suffix == ".npz":
        with np.load(path) as npz:
            log = {name: np.asarray(npz[name], dtype=np.float64) for name in npz.files}
    elif path.suffix == ".csv":
        with path.open(newline="") as f:
            rows = list(csv.DictReader(f))
        if not rows:
            raise UserError(f"{path}: no rows")
        try:
            log = {name: np.array([float(r[name]) for r in rows]) for name in rows[0]}
        except (TypeError, ValueError):
            raise UserError(f"{path}: every cell must be a number") from None
    else:
        raise UserError(f"{path}: expected a .csv or .npz log")
    missing = [c for c in COLUMNS if c not in log]
    if missing:
        raise UserError(f"{path}: missing column(s) {missing} (docs/sysid.md)")
    unknown = set(log) - set(COLUMNS) - {TRIAL}
    if unknown:
        raise UserError(f"{path}: unknown column(s) {sorted(unknown)} (docs/sysid.md)")
    if len({v.shape for v in log.values()}) != 1 or log["time"].ndim != 1:
        raise UserError(f"{path}: every column must be 1-D and of one length")
    return log


def resample(log: Mapping[str, np.ndarray]) -> TensorDict:
    """Recorded trials ``(N, T)``: measurement, action, valid, participant (module doc)."""
    trial_ids = log.get(TRIAL, np.zeros_like(log["time"]))
    trials = []
    for trial in np.unique(trial_ids):
        rows = trial_ids == trial
        time = log["time"][rows]
        if len(time) < 2 or not np.all(np.diff(time) > 0):
            raise UserError(f"trial {trial:g}: time must increase, with at least 2 samples")
        grid = time[0] + keys.CONTROL_DT * np.arange(int((time[-1] - time[0]) / keys.CONTROL_DT))
        held = np.clip(np.searchsorted(time, grid + 1e-9, side="right") - 1, 0, len(time) - 1)
        col = {c: np.interp(grid, time, log[c][rows]) for c in INTERPOLATED}
        col.update({c: log[c][rows][held] for c in HELD})
        if abs(col["yaw"][0]) > START_YAW_LIMIT:
            raise UserError(
                f"trial {trial:g}: starts at yaw {col['yaw'][0]:.3f} rad; the env starts at 0 "
                f"(within {START_YAW_LIMIT} rad)"
            )
        col["yaw"] = col["yaw"] - col["yaw"][0]
        velocity = [col["vx"], col["vy"], col["vz"]]
        measurement = np.stack(
            [col["x"], col["y"], col["z"], *velocity, col["yaw"]]
            + [col[c] for c in ("fx", "fy", "fz", "tx", "ty", "tz")],
            -1,
        )
        action = np.stack([*velocity, col["yaw_rate"] * keys.CONTROL_DT], -1)
        trials.append((measurement, action))
    steps = min(len(m) for m, _ in trials) // keys.STEPS_PER_DECISION * keys.STEPS_PER_DECISION
    if steps == 0:
        raise UserError(f"the shortest trial lasts under {keys.STEPS_PER_DECISION} ticks")
    n = len(trials)
    return TensorDict(
        {
            keys.MEASUREMENT: torch.tensor(np.stack([m[:steps] for m, _ in trials])).float(),
            keys.ACTION: torch.tensor(np.stack([a[:steps] for _, a in trials])).float(),
            keys.VALID: torch.ones(n, dtype=torch.bool),
            keys.PARTICIPANT: torch.zeros(n, dtype=torch.long),
        },
        batch_size=[n],
    )


def convert_log(path: str | Path, out: str | Path) -> dict[str, Any]:
    """Converts a log to a recorded-trials directory ``out/chunk_00000/``; returns a summary."""
    out = Path(out)
    if (out / "chunk_00000").exists():
        raise UserError(f"{out} already holds recorded trials; choose another --out")
    trials = resample(read_log(path))
    trials.memmap(out / "chunk_00000")
    return {
        "trials": trials.batch_size[0],
        "steps": int(trials[keys.MEASUREMENT].shape[1]),
        "out": str(out),
    }


__all__ = ["COLUMNS", "convert_log", "read_log", "resample"]
