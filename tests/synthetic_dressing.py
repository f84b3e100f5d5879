"""A synthetic stand-in for simulated dressing trials, for fast learning tests.

Measurements follow simple dynamics driven by the action held for 20 steps (first-order
velocity tracking, integrated position and yaw, a low-pass "garment" force that grows as the
gripper moves along a virtual arm, torque = lever x force). The force map is a deterministic
nonlinear function of the measurement history: a Gaussian bump under the gripper whose
amplitude is |f|, low-pass filtered over time.

Example:
    >>> from synthetic_dressing import make_dataset
    >>> data = make_dataset(n_trials=4, n_blocks=3)
    >>> data["measurement"].shape, data["force_map"].shape, data["action"].shape
    (torch.Size([4, 60, 13]), torch.Size([4, 60, 37]), torch.Size([4, 60, 4]))
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from hmpc.keys import (
    ACTION,
    CONTROL_DT,
    FORCE_MAP,
    MEASUREMENT,
    N_TAXELS,
    PARTICIPANT,
    STEPS_PER_DECISION,
    VALID,
)

_TAXEL_X = torch.linspace(0.0, 0.6, N_TAXELS)


def make_dataset(
    n_trials: int = 96, n_blocks: int = 6, seed: int = 0, n_participants: int = 8
) -> TensorDict:
    """``n_trials`` trials of ``20 * n_blocks`` steps in the hmpc.train dataset format."""
    g = torch.Generator().manual_seed(seed)

    def uniform(lo: float, hi: float, *shape: int) -> torch.Tensor:
        return lo + (hi - lo) * torch.rand(*shape, generator=g)

    n, steps = n_trials, n_blocks * STEPS_PER_DECISION
    block_actions = torch.cat(
        [
            uniform(0.0, 0.25, n, n_blocks, 1),
            uniform(-0.1, 0.1, n, n_blocks, 2),
            uniform(-0.02, 0.02, n, n_blocks, 1),
        ],
        dim=-1,
    )
    action = block_actions.repeat_interleave(STEPS_PER_DECISION, dim=1)
    pos = torch.stack([uniform(-0.05, 0.1, n), uniform(-0.05, 0.05, n), uniform(-0.06, 0.06, n)], 1)
    vel = torch.zeros(n, 3)
    yaw = uniform(-0.2, 0.2, n, 1)
    force = torch.zeros(n, 3)
    fmap = torch.zeros(n, N_TAXELS)
    measurements, maps = [], []
    for t in range(steps):
        lever = 0.1 * torch.cat([yaw.cos(), yaw.sin(), torch.zeros(n, 1)], dim=1)
        measurements.append(torch.cat([pos, vel, yaw, force, torch.linalg.cross(lever, force)], 1))
        maps.append(fmap)
        a = action[:, t]
        vel = vel + 0.3 * (a[:, :3] - vel) + uniform(-8e-4, 8e-4, n, 3)
        pos = pos + vel * CONTROL_DT
        yaw = yaw + a[:, 3:]
        # The garment drags harder the further along the arm and the closer to its axis.
        grip = torch.sigmoid(40.0 * (0.05 - pos[:, 1:].norm(dim=1, keepdim=True)))
        target = torch.cat(
            [-(1.0 + 15.0 * pos[:, :1].clamp_min(0)) * grip, -20.0 * pos[:, 1:2], -20 * pos[:, 2:]],
            dim=1,
        )
        force = force + 0.15 * (target - force)
        bump = torch.exp(-((pos[:, :1] - _TAXEL_X) ** 2) / (2 * 0.05**2))
        fmap = 0.8 * fmap + 0.2 * force.norm(dim=1, keepdim=True) * bump
    valid = torch.ones(n, dtype=torch.bool)
    valid[::17] = False  # a few unusable trials, as the simulator's sim_error would mark
    measurement = torch.stack(measurements, 1)
    measurement[~valid] = float("nan")
    return TensorDict(
        {
            MEASUREMENT: measurement,
            FORCE_MAP: torch.stack(maps, 1),
            ACTION: action,
            VALID: valid,
            PARTICIPANT: torch.arange(n) % n_participants,
        },
        batch_size=[n],
    )
