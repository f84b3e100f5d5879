"""Recorded trials, their open-loop replay in the simulator, and the F/T error of a replay.

A recorded-trials directory has the collection layout (`hmpc.data.dataset`): ``chunk_*/``
memory-mapped TensorDicts of batch ``(n,)`` with ``measurement`` (n, T, 13), ``action``
(n, T, 4) and ``valid`` (n,); ``force_map`` and the other entries are optional here (a robot
has no force map). ``measurement[:, 0]`` is the first reading after the tare, its position the
gripper's start; ``action[:, t]`` follows ``measurement[:, t]``.

:func:`replay` runs every (garment, trial) pair in ONE batched env: env ``g * N + n`` wears
garment ``g`` and replays trial ``n`` from its recorded start, open loop, with no velocity noise.

What drives the replayed gripper (:func:`replay_actions`): ``path`` (the default) moves it
along the recorded positions and yaw, i.e. the motion the robot executed, which its commands
only approximate (a robot's compliance; the env's ``velocity_noise``); ``command`` replays the
recorded actions themselves, exact only for a recording without velocity noise.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from hmpc import keys
    >>> trials = TensorDict({keys.MEASUREMENT: torch.zeros(1, 20, 13),
    ...                      keys.ACTION: torch.zeros(1, 20, 4)}, batch_size=[1])
    >>> trials[keys.MEASUREMENT][..., keys.FORCE] = 1.0
    >>> sim = torch.zeros(2, 1, 20, 13)
    >>> sim[1, ..., keys.FORCE] = 1.0
    >>> channel_errors(sim, trials[keys.MEASUREMENT])["force"].tolist()
    [1.0, 0.0]
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import torch
from tensordict import TensorDict

from hmpc import keys
from hmpc.config import UserError
from hmpc.data.dataset import read_chunks
from hmpc.envs import DressingConfig, DressingEnv
from hmpc.envs.dressing.garment import GarmentConfig

CHANNELS = {"force": keys.FORCE, "torque": keys.TORQUE}  # the F/T channels a fit may weigh
START_YAW_TOLERANCE = 1e-6  # rad: the env starts every trial at yaw 0
REPLAYS = ("path", "command")  # what drives a replay's gripper (module doc)


def load_trials(path: str | Path) -> TensorDict:
    """The valid recorded trials of a directory (module doc): measurement and action."""
    path = Path(path)
    parts = [
        part[part[keys.VALID]].select(keys.MEASUREMENT, keys.ACTION)
        for part in read_chunks(
            path, (keys.MEASUREMENT, keys.ACTION, keys.VALID), (), "hmpc sysid-record"
        )
    ]
    trials = torch.cat(parts, 0)
    check_trials(trials, str(path))
    return trials


def check_trials(trials: TensorDict, where: str) -> None:
    """:class:`UserError` naming the first problem with recorded trials (module doc)."""
    if trials.batch_size[0] == 0:
        raise UserError(f"{where}: no valid trial")
    meas, action = trials[keys.MEASUREMENT], trials[keys.ACTION]
    n, t = meas.shape[:2]
    if meas.shape != (n, t, keys.MEAS_DIM) or action.shape != (n, t, keys.ACTION_DIM):
        raise UserError(
            f"{where}: measurement must be (N, T, {keys.MEAS_DIM}) and action "
            f"(N, T, {keys.ACTION_DIM}), got {tuple(meas.shape)} and {tuple(action.shape)}"
        )
    if t < 2:
        raise UserError(f"{where}: trials need at least 2 steps, got {t}")
    if not (torch.isfinite(meas).all() and torch.isfinite(action).all()):
        raise UserError(f"{where}: NaN/inf in a valid trial's measurement or action")
    if meas[:, 0, keys.YAW].abs().max() > START_YAW_TOLERANCE:
        raise UserError(f"{where}: every trial must start at yaw 0 (the env's start)")


def replay_actions(trials: TensorDict, mode: str) -> torch.Tensor:
    """(N, T, 4) actions a replay applies (module doc); ``path``: action t moves the gripper
    from reading t's position and yaw to reading t + 1's (the last action repeats the one
    before: nothing reads its result).

    Example:
        >>> meas = torch.zeros(1, 3, 13)
        >>> meas[0, :, 0] = torch.tensor([0.0, 0.001, 0.003])
        >>> trials = TensorDict({keys.MEASUREMENT: meas, keys.ACTION: torch.zeros(1, 3, 4)}, [1])
        >>> replay_actions(trials, "path")[0, :, 0]
        tensor([0.1000, 0.2000, 0.2000])
    """
    if mode == "command":
        return trials[keys.ACTION]
    if mode != "path":
        raise UserError(f"unknown replay {mode!r}; expected one of {list(REPLAYS)}")
    meas = trials[keys.MEASUREMENT]
    delta = meas[:, 1:] - meas[:, :-1]
    moves = torch.cat([delta[..., keys.POS] / keys.CONTROL_DT, delta[..., keys.YAW]], -1)
    return torch.cat([moves, moves[:, -1:]], 1)


def make_replay_env(config: DressingConfig, batch: int, device: str = "cpu") -> DressingEnv:
    """The env a replay steps: ``config`` without velocity noise (open loop means the same
    gripper path for every garment)."""
    return DressingEnv(dataclasses.replace(config, velocity_noise=0.0), batch, device=device)


def replay(
    env: DressingEnv, garments: Sequence[GarmentConfig], trials: TensorDict, mode: str = "path"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Replays every trial with every garment: measurements (G, N, T, 13) and sim_error (G, N).

    ``env`` must have batch ``G * N``; its participant is every trial's arm. The rows repeat
    the recorded layout: row 0 is the reset reading, row t + 1 the result of action t
    (:func:`replay_actions` of ``mode``).
    """
    n_g, (n, t) = len(garments), trials[keys.MEASUREMENT].shape[:2]
    batch = n_g * n
    if env.batch_size[0] != batch:
        raise ValueError(f"replay of {n_g} garments x {n} trials needs batch {batch}")
    if env.config.velocity_noise != 0:
        raise ValueError("replay needs an env without velocity noise (make_replay_env)")
    env.set_garments([g for g in garments for _ in range(n)])
    starts = trials[keys.MEASUREMENT][:, 0, keys.POS].repeat(n_g, 1)
    actions = replay_actions(trials, mode).repeat(n_g, 1, 1)
    out, _, error = run_open_loop(env, starts, actions)
    return out.reshape(n_g, n, t, -1), error.reshape(n_g, n)


def run_open_loop(
    env: DressingEnv, starts: torch.Tensor, actions: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Env b starts at ``starts[b]`` (B, 3) and applies ``actions[b, t]`` (B, T, 4) after its
    reading t; returns measurement (B, T, 13), force_map (B, T, 37) and sim_error (B,), on CPU.

    Nothing ends a trial early (a safety stop or a divergence is only recorded)."""
    batch, t = actions.shape[:2]
    dev = env.device
    meas = torch.empty(batch, t, keys.MEAS_DIM, device=dev)
    fmap = torch.empty(batch, t, keys.N_TAXELS, device=dev)
    error = torch.zeros(batch, dtype=torch.bool, device=dev)
    env.set_start_positions(starts)
    try:
        with torch.no_grad():
            td = env.reset()
            meas[:, 0], fmap[:, 0] = td[keys.MEASUREMENT], td[keys.FORCE_MAP]
            for step in range(t - 1):
                td = env.step(td.set(keys.ACTION, actions[:, step].to(dev)))["next"]
                meas[:, step + 1], fmap[:, step + 1] = td[keys.MEASUREMENT], td[keys.FORCE_MAP]
                error |= td[keys.SIM_ERROR][:, 0]
    finally:
        env.set_start_positions(None)
    return meas.cpu(), fmap.cpu(), error.cpu()


def window_means(x: torch.Tensor, window: int) -> torch.Tensor:
    """``x`` (..., T, D) as means over consecutive windows of ``window`` steps (..., T // window,
    D), a trailing part shorter than a window left out; ValueError outside [1, T]."""
    steps = x.shape[-2]
    if not 1 <= window <= steps:
        raise ValueError(f"window must lie in [1, {steps}] steps (a trial's length), got {window}")
    usable = steps // window * window
    return x[..., :usable, :].unflatten(-2, (usable // window, window)).mean(-2)


def channel_errors(
    simulated: torch.Tensor, recorded: torch.Tensor, window: int = 1
) -> dict[str, torch.Tensor]:
    """Per channel, the (G,) RMSE over trials, steps and axes of (G, N, T, 13) replays
    against the (N, T, 13) recording.

    ``window > 1`` compares means over consecutive windows of that many steps instead of the
    steps themselves (a trailing part shorter than a window is left out): the level of the
    force over a stretch of a trial, which the garment's parameters move smoothly, rather than
    the timing of each fold and slip, which they move chaotically (docs/sysid.md).
    """
    out = {}
    for name, sl in CHANNELS.items():
        diff = window_means(simulated[..., sl] - recorded[None, ..., sl], window)
        out[name] = diff.pow(2).flatten(1).mean(1).sqrt()
    return out


def synthetic_nll(
    simulated: torch.Tensor,
    recorded: torch.Tensor,
    window: int,
    weights: Mapping[str, float],
) -> torch.Tensor:
    """(G,) negative log synthetic likelihood (Wood 2010) of the (N, T, 13) recording under each
    garment's K replays (G, K, N, T, 13), per summary.

    The summaries are the F/T means over consecutive windows of ``window`` steps, each channel
    scaled by the square root of its weight; each is taken as a Gaussian with the K replays'
    mean and variance, the variance floored by the recording's own white-noise level over a
    window (half the variance of its step-to-step differences, divided by ``window``). Where
    contact is chaotic a garment that slips less has replays bunched near the recording's
    mean path and so a low squared error while missing the recording's spread; the likelihood
    charges that spread.

    Example: a recording 0.5 N off two garments' mean path, one spread by 1 N, one by 0.01 N;
    the second has the lower squared error of the two and the far worse likelihood.

        >>> rec = torch.full((1, 4, 13), 0.5)
        >>> noise = torch.randn(2, 64, 1, 4, 13, generator=torch.Generator().manual_seed(0))
        >>> replays = noise * torch.tensor([1.0, 0.01]).view(2, 1, 1, 1, 1)
        >>> nll = synthetic_nll(replays, rec, 1, {"force": 1.0})
        >>> bool(nll[0] < 1.0 < 100.0 < nll[1])
        True
    """
    if simulated.dim() != 5:
        raise ValueError(f"simulated must be (G, K, N, T, 13), got {tuple(simulated.shape)}")
    if simulated.shape[1] < 2:
        raise ValueError("the synthetic likelihood needs at least 2 replays per garment")
    r_parts, s_parts, floors = [], [], []
    for name, w in weights.items():
        if w <= 0:
            continue
        sl = CHANNELS[name]
        r_parts.append(math.sqrt(w) * window_means(recorded[..., sl], window).flatten(-3))
        s_parts.append(math.sqrt(w) * window_means(simulated[..., sl], window).flatten(-3))
        noise = recorded[..., sl].diff(dim=-2).var() / 2
        floors.append(torch.full_like(r_parts[-1], float(w * noise / window)))
    r, s, floor = torch.cat(r_parts, -1), torch.cat(s_parts, -1), torch.cat(floors, -1)
    var = s.var(1) + floor.clamp_min(1e-12)
    return 0.5 * ((r - s.mean(1)) ** 2 / var + var.log()).mean(-1)


def weighted_loss(errors: Mapping[str, torch.Tensor], weights: Mapping[str, float]) -> torch.Tensor:
    """(G,) loss: the weighted sum of the channels' mean squared errors."""
    return sum(w * errors[name].pow(2) for name, w in weights.items())


__all__ = [
    "CHANNELS",
    "channel_errors",
    "synthetic_nll",
    "window_means",
    "check_trials",
    "load_trials",
    "make_replay_env",
    "REPLAYS",
    "replay",
    "replay_actions",
    "run_open_loop",
    "weighted_loss",
]
