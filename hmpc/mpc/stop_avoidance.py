"""Ranking last the held actions that the model predicts will trip the safety stop.

The oracle ranks last every candidate whose true rollout ends the trial, the 10 N stop
included (:mod:`hmpc.mpc.oracle`); the paper's J alone does not see the stop, so a learned
controller whose forecast of the arm's force map is low drives into it. The predictor G
forecasts the end-effector force itself, the quantity the safety monitor reads, so the learned
controller can rank candidates the same way from its own forecast: :class:`StopAvoidance`
adds ``weight`` per newton by which the forecast |F| at the gripper exceeds ``max_force``
less ``margin`` at any step of the hold. With a weight far above any J a candidate forecast to
stay under the limit always wins, and when none is, the one forecast to exceed it least wins.
The margin is for a forecast that is uncertain: G forecasts the mean over arms it cannot tell
apart, so a candidate forecast at 9 N trips the 10 N stop on some of them.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import nn

from hmpc.keys import FORCE, MEAS_DIM


class StopAvoidance(nn.Module):
    """Cost (*B, K) of K held actions from their forecast measurements (*B, K, H, 13).

    Args:
        max_force: the safety monitor's limit on |F| at the end effector [N].
        weight: cost per newton of forecast |F| above the limit less the margin (the largest
            over the hold).
        margin: how far below ``max_force`` a forecast starts to cost [N], in [0, max_force).

    Example:
        >>> avoid = StopAvoidance(max_force=10.0, weight=1e4, margin=1.0)
        >>> forecast = torch.zeros(1, 2, 20, 13)
        >>> forecast[0, 0, -1, 7] = 9.5              # candidate 0: 9.5 N along X at the end
        >>> forecast[0, 1, :, 9] = 4.0               # candidate 1: 4 N along Z throughout
        >>> avoid(forecast).tolist()
        [[5000.0, 0.0]]
    """

    def __init__(self, max_force: float, weight: float, margin: float = 0.0) -> None:
        super().__init__()
        if not 0 < max_force < float("inf"):
            raise ValueError(f"stop_avoidance: max_force must be > 0 [N], got {max_force!r}")
        if not 0 < weight < float("inf"):
            raise ValueError(f"stop_avoidance.weight must be > 0, got {weight!r}")
        if not 0 <= margin < max_force:
            raise ValueError(
                f"stop_avoidance.margin must be in [0, max_force = {max_force}) [N], got {margin!r}"
            )
        self.max_force, self.weight, self.margin = float(max_force), float(weight), float(margin)

    @classmethod
    def from_config(cls, config: Mapping | None, max_force: float) -> StopAvoidance | None:
        """From the ``stop_avoidance`` section of ``recipes/mpc.yaml`` (``{weight, margin}``)
        and the safety section's ``max_force``; ``None`` (off) for null."""
        if config is None:
            return None
        if not isinstance(config, Mapping) or set(config) != {"weight", "margin"}:
            got = sorted(config) if isinstance(config, Mapping) else config
            raise ValueError(
                f"the stop_avoidance section needs exactly ['margin', 'weight'], got {got}"
            )
        return cls(float(max_force), float(config["weight"]), float(config["margin"]))

    def forward(self, measurements: torch.Tensor) -> torch.Tensor:
        if measurements.ndim < 3 or measurements.shape[-1] != MEAS_DIM:
            raise ValueError(
                f"forecast measurements must have shape (*B, K, H, {MEAS_DIM}), "
                f"got {tuple(measurements.shape)}"
            )
        peak = torch.linalg.vector_norm(measurements[..., FORCE], dim=-1).amax(-1)
        return self.weight * (peak - (self.max_force - self.margin)).clamp_min(0)


__all__ = ["StopAvoidance"]
