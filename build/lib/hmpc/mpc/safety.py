"""The safety monitor: it halts an env on measurements alone, and has the last word.

It depends on measurements only, never on a model: once the end-effector force exceeds
``max_force`` or the gripper leaves the workspace box, the env's action is zero until a new trial.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from enum import IntEnum

import torch
from torch import nn

from hmpc.keys import FORCE, POS


class StopCause(IntEnum):
    """Why the safety monitor halted an env (``STOP_CAUSE``)."""

    NONE = 0
    FORCE = 1  # |F| at the end effector above max_force
    WORKSPACE = 2  # gripper position outside the workspace box
    INVALID = 3  # the measurement was not finite


class SafetyMonitor(nn.Module):
    """Halts an env on measurements alone: end-effector force or gripper position out of bounds.

    Stateless: the latch (``stopped``, ``cause``) is passed in and returned, so that it can
    travel in a tensordict. Once tripped, nothing a planner returns can clear it (only a new
    trial does), and :meth:`gate` zeroes the action of every tripped env. It holds no
    reference to any model.

    Args:
        max_force: limit on ``|F|`` (the measurement's force channels) [N].
        workspace_low, workspace_high: the box the gripper position must stay in [m, torso frame].

    Example:
        >>> monitor = SafetyMonitor(10.0, [-1.0] * 3, [1.0] * 3)
        >>> x = torch.zeros(2, 13)
        >>> x[1, 7] = 12.0  # 12 N along X on env 1
        >>> stopped, cause = monitor.check(x, *monitor.initial_latch(2))
        >>> stopped[:, 0].tolist(), cause[:, 0].tolist()
        ([False, True], [0, 1])
        >>> monitor.gate(torch.full((2, 4), 0.1), stopped)[:, 0].tolist()
        [0.10000000149011612, 0.0]
        >>> monitor.check(torch.zeros(2, 13), stopped, cause)[0][:, 0].tolist()  # latched
        [False, True]
    """

    def __init__(
        self,
        max_force: float,
        workspace_low: Sequence[float],
        workspace_high: Sequence[float],
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__()
        if not 0 < max_force < float("inf"):
            raise ValueError(f"max_force must be a positive number of newtons, got {max_force!r}")
        low = torch.as_tensor(workspace_low, dtype=torch.float32, device=device)
        high = torch.as_tensor(workspace_high, dtype=torch.float32, device=device)
        if low.shape != (3,) or high.shape != (3,):
            raise ValueError("workspace_low and workspace_high must be 3 numbers each")
        if not (torch.isfinite(low).all() and torch.isfinite(high).all() and (low < high).all()):
            raise ValueError(f"workspace box needs finite low < high, got {low} and {high}")
        self.max_force = float(max_force)
        self.register_buffer("workspace_low", low)
        self.register_buffer("workspace_high", high)

    @classmethod
    def from_config(cls, config: Mapping, device: torch.device | str = "cpu") -> SafetyMonitor:
        """Builds the monitor from the ``safety`` section of ``recipes/mpc.yaml``."""
        expected = {"max_force", "workspace_low", "workspace_high"}
        if set(config) != expected:
            raise ValueError(
                f"safety section needs exactly {sorted(expected)}, got {sorted(config)}"
            )
        return cls(**config, device=device)

    def initial_latch(self, batch_size: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``stopped`` (B, 1) False and ``cause`` (B, 1) ``StopCause.NONE`` for new trials."""
        device = self.workspace_low.device
        return (
            torch.zeros(batch_size, 1, dtype=torch.bool, device=device),
            torch.zeros(batch_size, 1, dtype=torch.long, device=device),
        )

    def check(
        self, measurement: torch.Tensor, stopped: torch.Tensor, cause: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The latch (B, 1) after a (B, 13) measurement; a non-finite row trips ``INVALID``."""
        x = measurement
        invalid = ~torch.isfinite(x).all(dim=-1, keepdim=True)
        force = x[:, FORCE].norm(dim=-1, keepdim=True) > self.max_force
        position = x[:, POS]
        outside = ((position < self.workspace_low) | (position > self.workspace_high)).any(
            -1, keepdim=True
        )
        stopped, cause = stopped.clone(), cause.clone()
        for reason, hit in (
            (StopCause.INVALID, invalid),
            (StopCause.FORCE, force & ~invalid),
            (StopCause.WORKSPACE, outside & ~invalid),
        ):
            new = hit & ~stopped
            cause[new] = int(reason)
            stopped |= new
        return stopped, cause

    def gate(self, action: torch.Tensor, stopped: torch.Tensor) -> torch.Tensor:
        """The action (B, 4) with every stopped env's row set to zero."""
        return torch.where(stopped, torch.zeros_like(action), action)
