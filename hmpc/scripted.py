"""A hand-written full-arm dressing path: proof that the task is physically solvable.

Forward along the forearm until 8 cm before the elbow; then turn the opening 45 degrees while
advancing 8 cm (so that the opening's plane passes diagonally around the elbow); then another
45 degrees while starting along the upper arm; then straight up the upper arm (+Y).
"""

from __future__ import annotations

import math

import torch

from hmpc import keys

SPEED = 0.1  # m/s
TURN_START = 0.08  # m before the elbow's X
# (steps, vx, vy, vz, total yaw over the segment)
SEGMENTS = (
    (100, 0.08, 0.0, 0.0, math.pi / 4),
    (100, 0.0, 0.05, 0.0, math.pi / 4),
)


class ScriptedDresser:
    """Open-loop ``(B, 13) -> (B, 4)`` policy for B envs whose elbows sit at ``elbow_x`` (B,).

    Example:
        >>> policy = ScriptedDresser(torch.tensor([0.31]))
        >>> policy(torch.zeros(1, 13))
        tensor([[0.1000, 0.0000, 0.0000, 0.0000]])
    """

    def __init__(self, elbow_x: torch.Tensor):
        self.elbow_x = elbow_x
        self.phase = torch.full_like(elbow_x, -1, dtype=torch.long)
        self.k = torch.zeros_like(self.phase)

    def __call__(self, measurement: torch.Tensor) -> torch.Tensor:
        x = measurement[:, keys.POS][:, 0]
        start = (self.phase < 0) & (x >= self.elbow_x - TURN_START)
        self.phase[start] = 0
        action = torch.zeros(len(x), keys.ACTION_DIM)
        for b in range(len(x)):
            p = int(self.phase[b])
            if p < 0:
                action[b, 0] = SPEED
                continue
            if p < len(SEGMENTS) and self.k[b] >= SEGMENTS[p][0]:
                self.phase[b] = p = p + 1
                self.k[b] = 0
            if p >= len(SEGMENTS):
                action[b, 1] = SPEED
                continue
            steps, vx, vy, vz, yaw = SEGMENTS[p]
            action[b] = torch.tensor([vx, vy, vz, yaw / steps])
            self.k[b] += 1
        return action
