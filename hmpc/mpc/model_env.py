"""The learned F o G as a TorchRL model-based environment: one step is one MPC decision.

A step holds ``action`` for ``horizon_steps`` env steps of 10 ms, asks the model for the
measurements and the force map that follow (``model.forecast``) and returns the reward ``-J``
(:class:`~hmpc.mpc.cost.HapticCost`). Planners (:class:`~hmpc.mpc.planner.FixedSetPlanner`,
torchrl's ``CEMPlanner`` / ``MPPIPlanner``) score candidates on it; the model's recurrent state
travels in the tensordict under ``MODEL_STATE`` (declared in ``observation_spec`` so that it
survives ``step``).
"""

from __future__ import annotations

import itertools
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase

from hmpc.keys import (
    ACTION,
    ACTION_DIM,
    ARM_CLEARANCE,
    ARM_NORMAL,
    MAX_SPEED,
    MAX_YAW_STEP,
    MEAS_DIM,
    MEASUREMENT,
    MODEL_STATE,
    STEPS_PER_DECISION,
    YAW,
)
from hmpc.mpc.clearance import ClearanceConstraint
from hmpc.mpc.cost import HapticCost
from hmpc.mpc.stop_avoidance import StopAvoidance


def action_spec(device: torch.device | str = "cpu") -> Bounded:
    """Bounds of a planned action: the +X half-space (``vx >= 0``) of the contract's box.

    ``project`` (which torchrl's planners apply to their samples) clamps into this box, i.e.
    onto the hemisphere facing +X within ``|v_i| <= 0.25`` m/s and ``|d_yaw| <= 0.02`` rad/step.
    """
    return Bounded(
        low=torch.tensor([0.0, -MAX_SPEED, -MAX_SPEED, -MAX_YAW_STEP]),
        high=torch.tensor([MAX_SPEED, MAX_SPEED, MAX_SPEED, MAX_YAW_STEP]),
        shape=(ACTION_DIM,),
        dtype=torch.float32,
        device=device,
    )


def _spec_like(td: TensorDictBase) -> Composite:
    """An unbatched ``Composite`` of ``Unbounded`` leaves with ``td``'s shapes and dtypes."""
    return Composite(
        {
            key: _spec_like(value)
            if isinstance(value, TensorDictBase)
            else Unbounded(shape=value.shape, dtype=value.dtype, device=value.device)
            for key, value in td.items()
        },
        device=td.device,
    )


def _model_device(model: nn.Module) -> torch.device:
    first = next(itertools.chain(model.parameters(), model.buffers()), None)
    return first.device if first is not None else torch.device("cpu")


class HapticModelEnv(ModelBasedEnvBase):
    """F o G wrapped as a TorchRL env whose step scores one held action for ``horizon_steps``.

    Not batch-locked: a tensordict of any batch shape ``(*B,)`` with ``MEASUREMENT`` (*B, 13),
    ``MODEL_STATE`` (the model's recurrent state, batch ``(*B,)``) and ``ACTION`` (*B, 4) is
    scored in one batched ``model.forecast`` call.

    The next observation is the predicted measurement at ``t + H`` with the model state after
    the decision: G's state for the held action (``model.commit``) and, with
    ``advance_estimator``, F's state advanced over the ``H`` predicted measurements
    (``model.estimate``), so that chaining steps composes F o G exactly. Planners that only
    need the cost use :meth:`score`, which skips that bookkeeping.

    Args:
        model: an ``hmpc.modules.HapticModel`` (or anything with its ``initial_state``,
            ``estimate``, ``forecast``, ``commit``; see ``docs/contracts.md``).
        cost: the cost J; the reward is ``-J``.
        horizon_steps: ``H``, env steps of 10 ms one decision looks ahead (1, 5, 20; longer
            horizons use the model's recursive composition).
        advance_estimator: run F over the predicted measurements at every step (``H`` estimator
            calls). Needed only when rollouts chain several decisions (torchrl planners with
            ``planning_horizon > 1``); without it the next state keeps F's state from before
            the step, which is exact for the one decision a step scores and saves that time.
        clearance: adds its cost for actions that bring the gripper too close to the arm; the
            tensordict then needs ``ARM_CLEARANCE`` (*B, 1) and ``ARM_NORMAL`` (*B, 3), which
            a step carries on (the clearance moved by the held action, the normal kept).
        stop_avoidance: adds its cost for actions whose forecast end-effector force passes the
            safety stop's limit during the hold.

    Example:
        >>> from hmpc.modules import ForceMapEstimator, HapticModel, MeasurementPredictor
        >>> model = HapticModel(ForceMapEstimator(), MeasurementPredictor())
        >>> env = HapticModelEnv(model, HapticCost(), horizon_steps=20)
        >>> td = env.reset(TensorDict(batch_size=[3]))
        >>> td[ACTION] = torch.tensor([0.1, 0.0, 0.0, 0.0]).expand(3, 4)
        >>> with torch.no_grad():
        ...     out = env.step(td)
        >>> out["next", "reward"].shape, out["next", MEASUREMENT].shape
        (torch.Size([3, 1]), torch.Size([3, 13]))
    """

    def __init__(
        self,
        model: nn.Module,
        cost: HapticCost,
        horizon_steps: int = STEPS_PER_DECISION,
        advance_estimator: bool = True,
        device: torch.device | str | None = None,
        clearance: ClearanceConstraint | None = None,
        stop_avoidance: StopAvoidance | None = None,
    ) -> None:
        device = torch.device(device) if device is not None else _model_device(model)
        super().__init__(world_model=model, device=device)
        if isinstance(horizon_steps, bool) or not isinstance(horizon_steps, int):
            raise TypeError(f"horizon_steps must be an int, got {horizon_steps!r}")
        if horizon_steps < 1:
            raise ValueError(f"horizon_steps must be >= 1, got {horizon_steps}")
        self.horizon_steps = horizon_steps
        self.advance_estimator = bool(advance_estimator)
        self.cost = cost.to(device)
        self.clearance = clearance
        self.stop_avoidance = stop_avoidance
        state = model.initial_state(1)
        self.observation_spec = Composite(
            {
                MEASUREMENT: Unbounded(shape=(MEAS_DIM,), dtype=torch.float32, device=device),
                MODEL_STATE: _spec_like(state[0]),
            },
            device=device,
        )
        if clearance is not None:
            for key, size in ((ARM_CLEARANCE, 1), (ARM_NORMAL, 3)):
                self.observation_spec[key] = Unbounded(shape=(size,), device=device)
        self.action_spec = action_spec(device)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32, device=device)

    @property
    def model(self) -> nn.Module:
        """The wrapped F o G (``world_model`` in torchrl's terms)."""
        return self.world_model

    def score(self, tensordict: TensorDictBase, actions: torch.Tensor) -> tuple[torch.Tensor, Any]:
        """Cost of K held actions from each of the ``(*B,)`` states, in one model call.

        Args:
            tensordict: ``MEASUREMENT`` (*B, 13) and ``MODEL_STATE`` (batch ``(*B,)``); with a
                clearance constraint also ``ARM_CLEARANCE`` and ``ARM_NORMAL``.
            actions: (*B, K, 4) candidate actions.

        Returns:
            The cost J, (*B, K), and the model's forecast for the flattened batch
            (``(prod(B), K)``, ready for ``model.commit``).
        """
        batch = tensordict.batch_size
        measurement = tensordict.get(MEASUREMENT)
        if measurement.shape != (*batch, MEAS_DIM):
            raise ValueError(
                f"{MEASUREMENT!r} must have shape {(*batch, MEAS_DIM)}, got {measurement.shape}"
            )
        if actions.ndim != len(batch) + 2 or actions.shape[:-2] != batch:
            raise ValueError(
                f"actions must have shape {(*batch, 'K', ACTION_DIM)}, got {actions.shape}"
            )
        if actions.shape[-1] != ACTION_DIM:
            raise ValueError(f"actions must end in {ACTION_DIM} entries, got {actions.shape}")
        if not torch.isfinite(measurement).all():
            raise ValueError(f"{MEASUREMENT!r} contains NaN or inf")
        state = tensordict.get(MODEL_STATE)
        if len(batch) != 1:
            # The model's API is flat (B,): fold every leading dim into it.
            measurement = measurement.reshape(-1, MEAS_DIM)
            state = state.reshape(-1)
            actions = actions.reshape(-1, *actions.shape[-2:])
        forecast = self.model.forecast(measurement, state, actions, self.horizon_steps)
        yaw = measurement[..., YAW]  # (B, 1): the gripper's heading psi_t, for d in J
        cost = self.cost(forecast.force_map, actions, self.horizon_steps, yaw)
        cost = cost.reshape(*batch, actions.shape[-2])
        if self.clearance is not None:
            clearance, normal = self._arm(tensordict)
            cost = cost + self.clearance(clearance, normal, actions.reshape(cost.shape + (-1,)))
        if self.stop_avoidance is not None:
            cost = cost + self.stop_avoidance(forecast.measurements).reshape(cost.shape)
        return cost, forecast

    def _arm(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        missing = [k for k in self.clearance.in_keys if k not in tensordict.keys()]
        if missing:
            raise KeyError(
                f"the clearance constraint needs {missing} in the tensordict (the dressing "
                "env's observation; a robot loop passes them to the controller's step)"
            )
        return tensordict.get(ARM_CLEARANCE), tensordict.get(ARM_NORMAL)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size
        action = tensordict.get(ACTION)
        cost, forecast = self.score(tensordict, action.unsqueeze(-2))
        n = forecast.measurements.shape[0]
        state = tensordict.get(MODEL_STATE).reshape(n)
        state = self.model.commit(
            state, forecast, torch.zeros(n, dtype=torch.long, device=self.device)
        )
        predicted = forecast.measurements[:, 0]  # (n, H, 13): the one held action
        if self.advance_estimator:
            for j in range(self.horizon_steps):
                _, state = self.model.estimate(predicted[:, j], state)
        out = TensorDict(
            {
                MEASUREMENT: predicted[:, -1].reshape(*batch, MEAS_DIM),
                MODEL_STATE: state.reshape(batch),
                "reward": -cost,
            },
            batch_size=batch,
            device=self.device,
        )
        if self.clearance is not None:  # an imagined step holds the action horizon_steps
            clearance, normal = self._arm(tensordict)
            moved = self.clearance.predicted(
                clearance, normal, action.unsqueeze(-2), self.horizon_steps
            )
            out.update({ARM_CLEARANCE: moved, ARM_NORMAL: normal})
        return out

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        # A fresh trial: zero (tared) measurement and the model's initial recurrent state.
        batch = tensordict.batch_size if tensordict is not None else self.batch_size
        n = batch.numel()
        out = TensorDict(
            {
                MEASUREMENT: torch.zeros(*batch, MEAS_DIM, device=self.device),
                MODEL_STATE: self.model.initial_state(n).reshape(batch),
            },
            batch_size=batch,
            device=self.device,
        )
        if self.clearance is not None and tensordict is not None:
            # Where the arm is comes from outside (the dressing env); a reset keeps it.
            out.update(tensordict.select(*self.clearance.in_keys, strict=False))
        return out
