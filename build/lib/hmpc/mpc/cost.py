"""The MPC cost J of the paper's equation (1), decoupled from the learned model.

.. math::

    J = w_1 \\Big(\\sum_i m_i |f_i|\\Big)^2
        - w_2 \\sum_{j=1}^{H} \\bar d \\cdot a_{j,v}
        + w_3 \\sum_{j=1}^{H} |a_{j,\\Delta\\psi}|

``f`` is the force map predicted at ``t + H`` (37 taxels), ``m`` a per-taxel weight (1 for every
taxel reproduces the paper's squared L1 norm; zeros drop body parts without retraining), and the
action is held over the horizon, so both sums are ``H`` times the per-step value.

``d`` is fixed in the torso frame by default (the paper: +X, along the forearm). With
``direction_frame="gripper"`` it turns with the gripper's measured yaw ``psi_t``,
``d = R_z(psi_t) d_bar``: identical to the paper while the heading is 0 (fist and forearm), and
once the controller has turned the opening at the elbow, "forward" points along the upper arm,
which a fixed +X never rewards (the paper's real arm was not exactly perpendicular; ours is).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import nn

from hmpc.keys import ACTION_DIM, N_TAXELS, TAXEL_GROUPS


def taxel_weights(parts: Sequence[str] | Mapping[str, float]) -> torch.Tensor:
    """Per-taxel weights (37,) selecting body parts of the force map.

    Args:
        parts: names from :data:`hmpc.keys.TAXEL_GROUPS` (``"fist"``, ``"forearm"``,
            ``"upper_arm"``), each weighted 1, or a mapping from those names to weights.

    Example:
        >>> w = taxel_weights(["fist"])
        >>> int(w.sum()), w[:9].tolist() == [1.0] * 9
        (9, True)
        >>> taxel_weights({"fist": 2.0, "forearm": 1.0})[[0, 9, 25]].tolist()
        [2.0, 1.0, 0.0]
    """
    items = parts.items() if isinstance(parts, Mapping) else ((name, 1.0) for name in parts)
    weights = torch.zeros(N_TAXELS)
    for name, weight in items:
        if name not in TAXEL_GROUPS:
            raise ValueError(f"unknown body part {name!r}; expected one of {sorted(TAXEL_GROUPS)}")
        weights[TAXEL_GROUPS[name]] = float(weight)
    return weights


DIRECTION_FRAMES = ("torso", "gripper")


class HapticCost(nn.Module):
    """Cost J of equation (1) for a held action and the force map it leads to.

    Args:
        w_force: ``w1``, weight of the squared (weighted) L1 norm of the force map.
        w_progress: ``w2``, reward per metre travelled along ``direction``.
        w_yaw: ``w3``, penalty per radian of yaw rotation.
        direction: ``d_bar``, the forward direction (+X, along the forearm).
        direction_frame: ``"torso"`` (``d = d_bar``, the paper) or ``"gripper"`` (``d_bar``
            turned by the gripper's yaw at decision time; :meth:`forward` then needs ``yaw``).
        taxels: per-taxel weights (37,) or body-part names/weights (see :func:`taxel_weights`);
            ``None`` weights every taxel 1.

    Example:
        >>> cost = HapticCost(taxels=["fist"])
        >>> force_map = torch.zeros(2, 37)
        >>> force_map[0, 0] = 2.0      # 2 N on the fist
        >>> force_map[1, 30] = 2.0     # 2 N on the upper arm: masked out
        >>> action = torch.tensor([0.1, 0.0, 0.0, 0.01])
        >>> cost(force_map, action, horizon_steps=20)
        tensor([-37.9000, -39.9000])
    """

    def __init__(
        self,
        w_force: float = 0.5,
        w_progress: float = 20.0,
        w_yaw: float = 0.5,
        direction: Sequence[float] = (1.0, 0.0, 0.0),
        direction_frame: str = "torso",
        taxels: torch.Tensor | Sequence[str] | Mapping[str, float] | None = None,
    ) -> None:
        super().__init__()
        if taxels is None:
            weights = torch.ones(N_TAXELS)
        elif isinstance(taxels, torch.Tensor):
            weights = taxels.detach().to(torch.float32).clone()
        else:
            weights = taxel_weights(taxels)
        if weights.shape != (N_TAXELS,):
            raise ValueError(f"taxel weights must have shape ({N_TAXELS},), got {weights.shape}")
        if not torch.isfinite(weights).all() or (weights < 0).any():
            raise ValueError("taxel weights must be finite and >= 0")
        direction_t = torch.as_tensor(direction, dtype=torch.float32)
        if direction_t.shape != (3,) or not torch.isfinite(direction_t).all():
            raise ValueError(f"direction must be 3 finite numbers, got {direction!r}")
        if direction_frame not in DIRECTION_FRAMES:
            raise ValueError(
                f"unknown direction_frame {direction_frame!r}; expected one of {DIRECTION_FRAMES}"
            )
        for name, value in (("w_force", w_force), ("w_progress", w_progress), ("w_yaw", w_yaw)):
            if not (value >= 0 and value < float("inf")):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        self.w_force = float(w_force)
        self.w_progress = float(w_progress)
        self.w_yaw = float(w_yaw)
        self.direction_frame = direction_frame
        # Buffers so that .to(device) moves them with the planner that owns the cost.
        self.register_buffer("taxel_weights", weights)
        self.register_buffer("direction", direction_t)
        # v . R_z(psi) d = cos(psi) (vx dx + vy dy) + sin(psi) (vy dx - vx dy) + vz dz: the three
        # brackets are v @ turning_basis, so turning d costs one matmul and a dot with
        # (cos, sin, 1) instead of rotating d for every yaw (the planner's hot path).
        dx, dy, dz = direction_t.tolist()
        basis = torch.tensor([[dx, -dy, 0.0], [dy, dx, 0.0], [0.0, 0.0, dz]])
        self.register_buffer("turning_basis", basis)

    @classmethod
    def from_config(cls, config: Mapping) -> HapticCost:
        """Builds the cost from the ``cost`` section of ``recipes/mpc.yaml``."""
        allowed = {"w_force", "w_progress", "w_yaw", "direction", "direction_frame", "taxels"}
        unknown = set(config) - allowed
        if unknown:
            raise ValueError(f"unknown cost settings {sorted(unknown)}; allowed: {sorted(allowed)}")
        return cls(**config)

    def forward(
        self,
        force_map: torch.Tensor,
        action: torch.Tensor,
        horizon_steps: int,
        yaw: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Cost of holding ``action`` for ``horizon_steps`` env steps.

        Args:
            force_map: (..., 37) force map predicted at ``t + horizon_steps`` [N].
            action: (..., 4) held action, broadcastable against ``force_map``'s leading dims.
            horizon_steps: ``H >= 1``, in 10 ms env steps.
            yaw: (...) the gripper's measured yaw ``psi_t`` [rad], broadcastable against the
                leading dims; required with ``direction_frame="gripper"``, ignored otherwise.

        Returns:
            (...) cost, the broadcast of the leading dims.
        """
        if force_map.shape[-1:] != (N_TAXELS,):
            raise ValueError(f"force_map must end in {N_TAXELS} taxels, got {force_map.shape}")
        if action.shape[-1:] != (ACTION_DIM,):
            raise ValueError(f"action must end in {ACTION_DIM} entries, got {action.shape}")
        if isinstance(horizon_steps, bool) or not isinstance(horizon_steps, int):
            raise TypeError(f"horizon_steps must be an int, got {horizon_steps!r}")
        if horizon_steps < 1:
            raise ValueError(f"horizon_steps must be >= 1, got {horizon_steps}")
        if not torch.isfinite(force_map).all():
            raise ValueError("force_map contains NaN or inf")
        if not torch.isfinite(action).all():
            raise ValueError("action contains NaN or inf")
        # |f|: the learned estimator may predict slightly negative forces; equation (1) is a norm.
        weighted_force = force_map.abs() @ self.taxel_weights
        velocity = action[..., :3]
        if self.direction_frame == "gripper":
            if yaw is None:
                raise ValueError('direction_frame="gripper" needs the gripper yaw')
            if not torch.isfinite(yaw).all():
                raise ValueError("yaw contains NaN or inf")
            turn = torch.stack([yaw.cos(), yaw.sin(), torch.ones_like(yaw)], -1)
            progress = torch.linalg.vecdot(velocity @ self.turning_basis, turn)
        else:
            progress = velocity @ self.direction
        force_term = self.w_force * weighted_force.square()
        return torch.sub(force_term, progress, alpha=self.w_progress * horizon_steps).add_(
            action[..., 3].abs(), alpha=self.w_yaw * horizon_steps
        )
