"""Scripted baselines behind the same safety monitor: the straight line and a hand-written path.

:class:`StraightLinePolicy` is the paper's baseline (one constant action). :class:`ScriptedDresser`
is a hand-written full-arm dressing path, proof that the task is physically solvable: forward
along the forearm until 8 cm before the elbow; then turn the opening 45 degrees while advancing
8 cm (so that the opening's plane passes diagonally around the elbow); then another 45 degrees
while starting along the upper arm; then straight up the upper arm (+Y).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Composite, Unbounded

from hmpc import keys
from hmpc.mpc.model_env import action_spec
from hmpc.mpc.policy import DecisionPolicy, mpc_recipe
from hmpc.mpc.safety import SafetyMonitor

SPEED = 0.1  # m/s
TURN_START = 0.08  # m before the elbow's X
# (steps, vx, vy, vz, total yaw over the segment)
SEGMENTS = (
    (100, 0.08, 0.0, 0.0, math.pi / 4),
    (100, 0.0, 0.05, 0.0, math.pi / 4),
)


class StraightLinePolicy(DecisionPolicy):
    """Baseline: one constant action (default 0.1 m/s along +X), behind the same safety monitor.

    Example:
        >>> policy = StraightLinePolicy(SafetyMonitor(10.0, [-1.0] * 3, [1.0] * 3))
        >>> td = policy.initial_state(1).update(
        ...     {"measurement": torch.zeros(1, 13), "is_init": torch.ones(1, 1, dtype=torch.bool)})
        >>> policy(td)["action"].tolist()
        [[0.10000000149011612, 0.0, 0.0, 0.0]]
    """

    def __init__(
        self,
        safety: SafetyMonitor,
        action: Sequence[float] = (0.1, 0.0, 0.0, 0.0),
        replan_every: int = keys.STEPS_PER_DECISION,
    ) -> None:
        constant = torch.as_tensor(action, dtype=torch.float32)
        if not action_spec().is_in(constant):
            raise ValueError(f"action {list(action)} is outside the action bounds (vx >= 0 ...)")
        super().__init__(safety, replan_every, constant=constant)

    @classmethod
    def from_recipe(cls, recipe: Mapping | str | Path) -> StraightLinePolicy:
        """The ``straight_line`` action and the ``safety`` section of ``recipes/mpc.yaml``."""
        recipe = mpc_recipe(recipe)
        action = (recipe.get("straight_line") or {}).get("action")
        if action is None:
            raise ValueError("MPC recipe is missing straight_line.action")
        return cls(SafetyMonitor.from_config(recipe["safety"]), action, recipe["replan_every"])

    def decide(
        self, tensordict: TensorDictBase, state: TensorDict, x: torch.Tensor, due: torch.Tensor
    ) -> torch.Tensor:
        return self.constant.expand(x.shape[0], keys.ACTION_DIM)


class ScriptedDresser(DecisionPolicy):
    """The hand-written path as an open-loop policy (no monitor) for B envs whose elbows sit at
    ``elbow_x`` (B,); its segment and the step within it travel in the tensordict.

    Example:
        >>> from hmpc.mpc.policy import StepController
        >>> StepController(ScriptedDresser(torch.tensor([0.31]))).step(torch.zeros(13))
        tensor([0.1000, 0.0000, 0.0000, 0.0000])
    """

    def __init__(self, elbow_x: torch.Tensor) -> None:
        steps = torch.tensor([s[0] for s in SEGMENTS])
        table = torch.tensor([[vx, vy, vz, yaw / n] for n, vx, vy, vz, yaw in SEGMENTS])
        super().__init__(None, 1, elbow_x=elbow_x, segment_steps=steps, segment_actions=table)

    def state_spec(self) -> Composite:
        spec = super().state_spec()
        spec[keys.SCRIPT_SEGMENT] = Unbounded(shape=(1,), dtype=torch.int64)
        spec[keys.SCRIPT_STEP] = Unbounded(shape=(1,), dtype=torch.int64)
        return spec

    def decide(
        self, tensordict: TensorDictBase, state: TensorDict, x: torch.Tensor, due: torch.Tensor
    ) -> torch.Tensor:
        n = len(SEGMENTS)
        phase = state[keys.SCRIPT_SEGMENT][:, 0] - 1  # -1: still approaching the elbow
        k = state[keys.SCRIPT_STEP][:, 0].clone()
        phase = torch.where((phase < 0) & (x[:, 0] >= self.elbow_x - TURN_START), 0, phase)
        inside = (phase >= 0) & (phase < n)
        turn = inside & (k >= self.segment_steps[phase.clamp(0, n - 1)])
        phase, k = torch.where(turn, phase + 1, phase), torch.where(turn, 0, k)
        inside = (phase >= 0) & (phase < n)
        action = torch.zeros(x.shape[0], keys.ACTION_DIM)
        action[phase < 0, 0] = SPEED
        action[phase >= n, 1] = SPEED
        action[inside] = self.segment_actions[phase[inside]]
        state[keys.SCRIPT_SEGMENT] = (phase + 1)[:, None]
        state[keys.SCRIPT_STEP] = torch.where(inside, k + 1, k)[:, None]
        return action
