"""Algorithm 1 (deep haptic MPC) as a 100 Hz ``step(measurement) -> action`` controller.

Every 10 ms :class:`HapticMPCController` feeds the measurement to the estimator F; every
``replan_every`` (20) steps it asks its planner for a new action, commits the predictor state
of that action and holds it until the next decision. A :class:`SafetyMonitor`, which looks at
measurements only, has the last word: once the end-effector force exceeds 10 N or the gripper
leaves the workspace box, the env's action is zero for good (latched).

Usage from a robot loop (B = 1; ``robot`` stands for your driver)::

    controller = HapticMPCController.from_recipe("recipes/mpc.yaml")  # loads F and G
    controller.reset()
    while True:
        x = robot.read_measurement()        # (13,): pos, vel, yaw, tared F/T, torso frame
        action = controller.step(x)         # (4,): vx, vy, vz [m/s], d_yaw [rad / 10 ms]
        if controller.stopped.any():        # the monitor tripped: action is zero, latched
            robot.halt()
            break
        robot.send_velocity(action)
        robot.sleep_until_next_tick()       # 100 Hz
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from enum import IntEnum
from pathlib import Path

import torch
from tensordict import TensorDict
from torch import nn
from torchrl.modules.planners import MPCPlannerBase

from hmpc.candidates import CandidateSet
from hmpc.cost import HapticCost
from hmpc.keys import (
    ACTION_DIM,
    FORCE,
    MEAS_DIM,
    MEASUREMENT,
    MODEL_STATE,
    POS,
    STEPS_PER_DECISION,
)
from hmpc.model_env import HapticModelEnv, action_spec
from hmpc.planner import Plan, build_planner, chains_decisions, plan_decision
from hmpc.recipe_yaml import parse_yaml

_RECIPE_SECTIONS = ("planner", "horizon_steps", "replan_every", "cost", "candidates", "safety")


def load_recipe(recipe: Mapping | str | Path) -> dict:
    """The MPC recipe as a dict: a mapping as is, or a YAML file such as ``recipes/mpc.yaml``."""
    if isinstance(recipe, (str, Path)):
        path = Path(recipe)
        if not path.is_file():
            raise FileNotFoundError(f"no MPC recipe at {path}")
        recipe = parse_yaml(path.read_text())
    if not isinstance(recipe, Mapping):
        raise ValueError(f"an MPC recipe must be a mapping, got {type(recipe).__name__}")
    missing = [key for key in _RECIPE_SECTIONS if key not in recipe]
    if missing:
        raise ValueError(f"MPC recipe is missing {missing}")
    return dict(recipe)


def load_model(checkpoints: Mapping | None) -> nn.Module:
    """The trained ``HapticModel`` from the recipe's ``checkpoints`` (estimator, predictor)."""
    paths = dict(checkpoints or {})
    if not paths.get("estimator") or not paths.get("predictor"):
        raise ValueError(
            "the MPC recipe names no model checkpoints: set checkpoints.estimator and "
            "checkpoints.predictor, or pass model="
        )
    for kind in ("estimator", "predictor"):
        if not Path(paths[kind]).is_file():
            raise FileNotFoundError(f"{kind} checkpoint not found: {paths[kind]}")
    # Imported here: the controller itself only needs the model's API, not its implementation.
    from hmpc.modules import load_haptic_model

    return load_haptic_model(paths["estimator"], paths["predictor"])


class StopCause(IntEnum):
    """Why the safety monitor halted an env (``SafetyMonitor.cause``)."""

    NONE = 0
    FORCE = 1  # |F| at the end effector above max_force
    WORKSPACE = 2  # gripper position outside the workspace box
    INVALID = 3  # the measurement was not finite


def as_measurement(
    measurement: torch.Tensor, batch_size: int, device: torch.device
) -> tuple[torch.Tensor, bool]:
    """(B, 13) float32 on ``device``, and whether the caller passed a single (13,) row."""
    x = torch.as_tensor(measurement, dtype=torch.float32, device=device)
    single = x.shape == (MEAS_DIM,) and batch_size == 1
    if not single and x.shape != (batch_size, MEAS_DIM):
        raise ValueError(
            f"measurement must have shape ({batch_size}, {MEAS_DIM})"
            + (f" or ({MEAS_DIM},)" if batch_size == 1 else "")
            + f", got {tuple(x.shape)}"
        )
    return (x.unsqueeze(0) if single else x), single


class SafetyMonitor:
    """Halts an env on measurements alone: end-effector force or gripper position out of bounds.

    The verdict is latched per env until :meth:`reset` (a new trial): nothing a planner
    returns can clear it, and :meth:`apply` zeroes the action of every tripped env. It holds
    no reference to any model.

    Args:
        max_force: limit on ``|F|`` (the measurement's force channels) [N].
        workspace_low, workspace_high: the box the gripper position must stay in [m, torso frame].
        batch_size: number of envs B.

    Example:
        >>> monitor = SafetyMonitor(10.0, [-1.0] * 3, [1.0] * 3, batch_size=2)
        >>> x = torch.zeros(2, 13)
        >>> x[1, 7] = 12.0  # 12 N along X on env 1
        >>> monitor.check(x).tolist()
        [False, True]
        >>> monitor.apply(torch.full((2, 4), 0.1))[:, 0].tolist()
        [0.10000000149011612, 0.0]
        >>> monitor.check(torch.zeros(2, 13)).tolist()  # latched
        [False, True]
    """

    def __init__(
        self,
        max_force: float,
        workspace_low: Sequence[float],
        workspace_high: Sequence[float],
        batch_size: int = 1,
        device: torch.device | str = "cpu",
    ) -> None:
        if not 0 < max_force < float("inf"):
            raise ValueError(f"max_force must be a positive number of newtons, got {max_force!r}")
        low = torch.as_tensor(workspace_low, dtype=torch.float32, device=device)
        high = torch.as_tensor(workspace_high, dtype=torch.float32, device=device)
        if low.shape != (3,) or high.shape != (3,):
            raise ValueError("workspace_low and workspace_high must be 3 numbers each")
        if not (torch.isfinite(low).all() and torch.isfinite(high).all() and (low < high).all()):
            raise ValueError(f"workspace box needs finite low < high, got {low} and {high}")
        self.max_force = float(max_force)
        self.workspace_low = low
        self.workspace_high = high
        self.device = torch.device(device)
        self.reset(batch_size)

    @classmethod
    def from_config(
        cls, config: Mapping, batch_size: int = 1, device: torch.device | str = "cpu"
    ) -> SafetyMonitor:
        """Builds the monitor from the ``safety`` section of ``recipes/mpc.yaml``."""
        expected = {"max_force", "workspace_low", "workspace_high"}
        if set(config) != expected:
            raise ValueError(
                f"safety section needs exactly {sorted(expected)}, got {sorted(config)}"
            )
        return cls(**config, batch_size=batch_size, device=device)

    @property
    def batch_size(self) -> int:
        return self._tripped.shape[0]

    @property
    def tripped(self) -> torch.Tensor:
        """(B,) bool, True for every env that has been halted (a copy)."""
        return self._tripped.clone()

    @property
    def cause(self) -> torch.Tensor:
        """(B,) int64 :class:`StopCause` of each env's first trip (a copy)."""
        return self._cause.clone()

    def reset(self, batch_size: int | None = None) -> None:
        """Clears the latch for a new trial (the only way to clear it)."""
        n = self.batch_size if batch_size is None else int(batch_size)
        if n < 1:
            raise ValueError(f"batch_size must be >= 1, got {n}")
        self._tripped = torch.zeros(n, dtype=torch.bool, device=self.device)
        self._cause = torch.zeros(n, dtype=torch.long, device=self.device)

    def check(self, measurement: torch.Tensor) -> torch.Tensor:
        """Updates the latch from a (B, 13) measurement and returns it, (B,) bool.

        A non-finite measurement trips its env (``StopCause.INVALID``), then raises
        ``ValueError``: a broken sensor must not be mistaken for a quiet one.
        """
        x, _ = as_measurement(measurement, self.batch_size, self.device)
        invalid = ~torch.isfinite(x).all(dim=-1)
        force = x[:, FORCE].norm(dim=-1) > self.max_force
        position = x[:, POS]
        outside = ((position < self.workspace_low) | (position > self.workspace_high)).any(-1)
        for cause, hit in (
            (StopCause.INVALID, invalid),
            (StopCause.FORCE, force & ~invalid),
            (StopCause.WORKSPACE, outside & ~invalid),
        ):
            new = hit & ~self._tripped
            self._cause[new] = int(cause)
            self._tripped |= new
        if invalid.any():
            rows = invalid.nonzero().flatten().tolist()
            raise ValueError(f"measurement contains NaN or inf (envs {rows}); halted them")
        return self.tripped

    def apply(self, action: torch.Tensor) -> torch.Tensor:
        """The action with every tripped env's row set to zero, (B, 4)."""
        expected = (self.batch_size, ACTION_DIM)
        if action.shape != expected:
            raise ValueError(f"action must have shape {expected}, got {tuple(action.shape)}")
        return torch.where(self._tripped.unsqueeze(-1), torch.zeros_like(action), action)


def check_replan_every(replan_every: int) -> int:
    """``tau_p``, env steps between decisions: an int >= 1, or ``ValueError``."""
    if isinstance(replan_every, bool) or not isinstance(replan_every, int) or replan_every < 1:
        raise ValueError(f"replan_every must be an int >= 1, got {replan_every!r}")
    return replan_every


class SafetyGatedController:
    """What every controller here shares: a step counter and a :class:`SafetyMonitor` that
    checks each measurement before, and zeroes the action after, whatever decides it."""

    def __init__(self, safety: SafetyMonitor) -> None:
        self.safety = safety
        self.reset()

    @property
    def stopped(self) -> torch.Tensor:
        """(B,) bool: the safety monitor halted these envs (their action is zero)."""
        return self.safety.tripped

    @property
    def t(self) -> int:
        """Env steps taken since :meth:`reset`."""
        return self._t

    def reset(self, batch_size: int | None = None) -> None:
        """Starts new trials: step 0, safety latch cleared."""
        self.safety.reset(batch_size)
        self._t = 0


class HapticMPCController(SafetyGatedController):
    """Algorithm 1: estimate every step, replan every ``replan_every`` steps, safety last.

    Args:
        planner: a planner on a :class:`~hmpc.model_env.HapticModelEnv` (``FixedSetPlanner``,
            or torchrl's ``CEMPlanner`` / ``MPPIPlanner``); the env's model is F o G.
        safety: the monitor; its ``batch_size`` is the controller's number of envs B.
        replan_every: ``tau_p``, env steps between decisions.

    Example:
        >>> from hmpc.modules import ForceMapEstimator, HapticModel, MeasurementPredictor
        >>> model = HapticModel(ForceMapEstimator(), MeasurementPredictor())
        >>> controller = HapticMPCController.from_recipe("recipes/mpc.yaml", model=model)
        >>> actions = [controller.step(torch.zeros(13)) for _ in range(40)]
        >>> actions[0].shape, controller.decisions, bool(controller.stopped.any())
        (torch.Size([4]), 2, False)
    """

    def __init__(
        self,
        planner: MPCPlannerBase,
        safety: SafetyMonitor,
        replan_every: int = STEPS_PER_DECISION,
    ) -> None:
        if not isinstance(planner.env, HapticModelEnv):
            raise TypeError(f"planner must plan on a HapticModelEnv, got {type(planner.env)}")
        self.planner = planner
        self.replan_every = check_replan_every(replan_every)
        super().__init__(safety)

    @classmethod
    def from_recipe(
        cls, recipe: Mapping | str | Path, model: nn.Module | None = None, batch_size: int = 1
    ) -> HapticMPCController:
        """Cost, candidates, planner, timing and safety from ``recipes/mpc.yaml``.

        ``model`` defaults to the recipe's checkpoints (``FileNotFoundError`` if missing).
        """
        recipe = load_recipe(recipe)
        if model is None:
            model = load_model(recipe.get("checkpoints"))
        env = HapticModelEnv(
            model,
            HapticCost.from_config(recipe["cost"]),
            recipe["horizon_steps"],
            advance_estimator=chains_decisions(recipe),
        )
        planner = build_planner(recipe, env, CandidateSet.from_config(recipe["candidates"]))
        safety = SafetyMonitor.from_config(recipe["safety"], batch_size, env.device)
        return cls(planner, safety, recipe["replan_every"])

    @property
    def env(self) -> HapticModelEnv:
        return self.planner.env

    @property
    def decisions(self) -> int:
        """Planner calls since :meth:`reset`."""
        return self._decisions

    @property
    def state(self) -> TensorDict:
        """The model's recurrent state after the latest step (batch ``(B,)``)."""
        return self._state

    @property
    def force_map(self) -> torch.Tensor | None:
        """(B, 37) the estimator's force map for the latest measurement."""
        return self._force_map

    @property
    def last_plan(self) -> Plan | None:
        """The latest decision: chosen action and index, every candidate's cost, the forecast."""
        return self._plan

    def reset(self, batch_size: int | None = None) -> None:
        """Starts new trials: fresh recurrent state, step 0, safety latch cleared."""
        super().reset(batch_size)
        self._state = self.env.model.initial_state(self.safety.batch_size)
        self._decisions = 0
        self._action = torch.zeros(self.safety.batch_size, ACTION_DIM, device=self.env.device)
        self._force_map = None
        self._plan = None

    @torch.inference_mode()
    def step(self, measurement: torch.Tensor) -> torch.Tensor:
        """One 10 ms tick: measurement (B, 13) (or (13,) when B = 1) -> action (B, 4) / (4,)."""
        x, single = as_measurement(measurement, self.safety.batch_size, self.env.device)
        self.safety.check(x)
        model = self.env.model
        self._force_map, self._state = model.estimate(x, self._state)
        if self._t % self.replan_every == 0:
            self._replan(x)
        self._t += 1
        action = self.safety.apply(self._action)
        return action[0] if single else action

    def _replan(self, x: torch.Tensor) -> None:
        td = TensorDict(
            {MEASUREMENT: x.clone(), MODEL_STATE: self._state},
            batch_size=[self.safety.batch_size],
            device=self.env.device,
        )
        plan = plan_decision(self.planner, td)
        if not torch.isfinite(plan.action).all():
            raise ValueError("the planner returned a non-finite action")
        self._state = self.env.model.commit(self._state, plan.forecast, plan.index)
        # Clamped to the action box (vx >= 0 included) whatever the planner returns.
        self._action = self.env.action_spec.project(plan.action.detach().clone())
        self._plan = plan
        self._decisions += 1


class StraightLineController(SafetyGatedController):
    """Baseline: one constant action (default 0.1 m/s along +X), behind the same safety monitor.

    Example:
        >>> monitor = SafetyMonitor(10.0, [-1.0] * 3, [1.0] * 3)
        >>> controller = StraightLineController(monitor)
        >>> controller.step(torch.zeros(13)).tolist()
        [0.10000000149011612, 0.0, 0.0, 0.0]
    """

    def __init__(
        self, safety: SafetyMonitor, action: Sequence[float] = (0.1, 0.0, 0.0, 0.0)
    ) -> None:
        constant = torch.as_tensor(action, dtype=torch.float32, device=safety.device)
        if not action_spec(safety.device).is_in(constant):
            raise ValueError(f"action {list(action)} is outside the action bounds (vx >= 0 ...)")
        self.constant = constant
        super().__init__(safety)

    @classmethod
    def from_recipe(
        cls, recipe: Mapping | str | Path, batch_size: int = 1
    ) -> StraightLineController:
        """The ``straight_line`` action and the ``safety`` section of ``recipes/mpc.yaml``."""
        recipe = load_recipe(recipe)
        action = (recipe.get("straight_line") or {}).get("action")
        if action is None:
            raise ValueError("MPC recipe is missing straight_line.action")
        return cls(SafetyMonitor.from_config(recipe["safety"], batch_size), action)

    def step(self, measurement: torch.Tensor) -> torch.Tensor:
        """One 10 ms tick: measurement (B, 13) (or (13,) when B = 1) -> action (B, 4) / (4,)."""
        x, single = as_measurement(measurement, self.safety.batch_size, self.safety.device)
        self.safety.check(x)
        self._t += 1
        action = self.safety.apply(self.constant.expand(self.safety.batch_size, ACTION_DIM))
        return action[0] if single else action
