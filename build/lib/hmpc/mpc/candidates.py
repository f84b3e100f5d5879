"""The fixed set of N = 28 candidate actions the planner scores at every decision (paper Sec. IV).

The set is declared in ``recipes/mpc.yaml`` as named velocity directions (scaled to one speed)
times yaw steps; :meth:`CandidateSet.from_config` builds and validates it. The recipe's set, at
0.1 m/s (diagonals 0.0707 m/s per axis), 7 directions x 4 yaw steps [rad per 10 ms step]:

=================  ====================  ====================================================
direction          velocity (m/s)        why
=================  ====================  ====================================================
forward            (0.1, 0, 0)           progress along the forearm (+X)
forward_down       (0.071, 0, -0.071)    duck under a catch at the fist while progressing
forward_up         (0.071, 0, 0.071)     lift over a catch at the fist while progressing
down               (0, 0, -0.1)          lower the opening at the fist without advancing
up                 (0, 0, 0.1)           raise the opening at the fist without advancing
around_elbow       (0.071, 0.071, 0)     arc around the elbow towards the upper arm
along_upper_arm    (0, 0.1, 0)           pull up the upper arm (+Y) once turned at the elbow
=================  ====================  ====================================================

yaw steps: -0.01 (undo an over-turn), 0 (hold the heading), +0.01 and +0.02 (turn the opening
from facing +X towards +Y at the elbow: 0.2 / 0.4 rad per 0.2 s decision).

Every velocity lies in the closed hemisphere facing +X (``vx >= 0``): the controller never moves
backwards, as in the paper. Candidate ``k`` is direction ``k // 4`` with yaw step ``k % 4``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch

from hmpc.keys import ACTION_DIM, MAX_SPEED, MAX_YAW_STEP

N_CANDIDATES = 28  # the paper's fixed set size


def validate_candidates(
    actions: torch.Tensor, names: Sequence[str] | None = None, count: int = N_CANDIDATES
) -> None:
    """Raises ``ValueError`` naming the first candidate that breaks the fixed-set rules.

    Rules: shape ``(count, 4)``, finite, ``vx >= 0`` (the +X hemisphere), ``|v_i| <= 0.25`` m/s,
    ``|d_yaw| <= 0.02`` rad/step, and no duplicates.

    Example:
        >>> bad = torch.zeros(28, 4)
        >>> bad[:, 2] = torch.linspace(-0.1, 0.1, 28)
        >>> bad[3, 0] = -0.1
        >>> validate_candidates(bad)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: candidate 3: vx = -0.1 < 0 moves backwards; ...
    """
    if actions.ndim != 2 or actions.shape[1] != ACTION_DIM:
        raise ValueError(
            f"candidates must have shape (N, {ACTION_DIM}), got {tuple(actions.shape)}"
        )
    if actions.shape[0] != count:
        raise ValueError(f"expected {count} candidate actions, got {actions.shape[0]}")
    if names is not None and len(names) != actions.shape[0]:
        raise ValueError(f"got {len(names)} names for {actions.shape[0]} candidates")
    for k, (vx, vy, vz, d_yaw) in enumerate(actions.tolist()):
        label = f"candidate {k}" + (f" ({names[k]})" if names is not None else "")
        if not all(abs(x) < float("inf") for x in (vx, vy, vz, d_yaw)):
            raise ValueError(f"{label}: not finite: {[vx, vy, vz, d_yaw]}")
        if vx < 0:
            raise ValueError(
                f"{label}: vx = {vx:.3g} < 0 moves backwards; "
                "candidates must lie in the +X hemisphere"
            )
        for axis, v in zip("xyz", (vx, vy, vz), strict=True):
            if abs(v) > MAX_SPEED:
                raise ValueError(f"{label}: |v{axis}| = {abs(v):.3g} m/s exceeds {MAX_SPEED} m/s")
        if abs(d_yaw) > MAX_YAW_STEP:
            raise ValueError(
                f"{label}: |d_yaw| = {abs(d_yaw):.3g} rad/step exceeds {MAX_YAW_STEP} rad/step"
            )
    duplicated = (actions[:, None] == actions[None]).all(-1).triu(1).nonzero()
    if len(duplicated):
        first, second = duplicated[0].tolist()
        raise ValueError(f"candidates {first} and {second} are the same action")


@dataclass(frozen=True)
class CandidateSet:
    """The fixed candidate actions, (N, 4) float32, with one readable name each.

    Example:
        >>> cs = CandidateSet.from_config(
        ...     {
        ...         "speed": 0.1,
        ...         "directions": {"forward": [1, 0, 0], "up": [0, 0, 1]},
        ...         "yaw_steps": [0.0, 0.01],
        ...     },
        ...     count=4,
        ... )
        >>> cs.names
        ('forward/yaw+0.000', 'forward/yaw+0.010', 'up/yaw+0.000', 'up/yaw+0.010')
        >>> cs.actions[3].tolist()
        [0.0, 0.0, 0.10000000149011612, 0.009999999776482582]
    """

    actions: torch.Tensor
    names: tuple[str, ...]

    def __post_init__(self) -> None:
        if len(self.names) != len(self.actions):
            raise ValueError(f"got {len(self.names)} names for {len(self.actions)} candidates")

    def __len__(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Position of the candidate called ``name``."""
        return self.names.index(name)

    @classmethod
    def from_config(cls, config: Mapping, count: int = N_CANDIDATES) -> CandidateSet:
        """Builds and validates the set from the ``candidates`` section of ``recipes/mpc.yaml``.

        ``config`` holds ``speed`` [m/s], ``directions`` (name -> 3-vector, normalised here and
        scaled to ``speed``) and ``yaw_steps`` [rad per step]; the set is their product, in that
        order.
        """
        allowed = {"speed", "directions", "yaw_steps"}
        if set(config) != allowed:
            raise ValueError(
                f"candidates section needs exactly {sorted(allowed)}, got {sorted(config)}"
            )
        speed = float(config["speed"])
        if not 0 < speed <= MAX_SPEED:
            raise ValueError(f"candidate speed must be in (0, {MAX_SPEED}] m/s, got {speed}")
        directions = config["directions"]
        yaw_steps = [float(y) for y in config["yaw_steps"]]
        if not isinstance(directions, Mapping) or not directions or not yaw_steps:
            raise ValueError("candidates need a non-empty name -> vector map and yaw steps")
        n = len(directions) * len(yaw_steps)
        if n != count:
            raise ValueError(
                f"{len(directions)} directions x {len(yaw_steps)} yaw steps = {n} candidates; "
                f"the fixed set must have {count}"
            )
        actions, names = [], []
        for name, vector in directions.items():
            direction = torch.as_tensor(vector, dtype=torch.float32)
            if direction.shape != (3,):
                raise ValueError(f"direction {name!r} must be 3 numbers, got {vector!r}")
            norm = direction.norm()
            if not norm > 0 or not torch.isfinite(norm):
                raise ValueError(f"direction {name!r} must be a finite non-zero vector")
            if direction[0] < 0:
                raise ValueError(
                    f"direction {name!r} = {vector} has vx < 0 and moves backwards; "
                    "candidates must lie in the +X hemisphere"
                )
            velocity = speed * direction / norm
            for d_yaw in yaw_steps:
                actions.append(torch.cat([velocity, torch.tensor([d_yaw])]))
                names.append(f"{name}/yaw{d_yaw:+.3f}")
        stacked = torch.stack(actions)
        validate_candidates(stacked, names, count)
        return cls(stacked, tuple(names))
