"""The learned haptic model: estimator F, predictor G and their composition F o G.

This is the API the planner and the controller use (``docs/contracts.md``). Measurements and
actions are raw (physical units); normalisation happens inside the modules.

Example:
    >>> import torch
    >>> from hmpc.modules import ForceMapEstimator, HapticModel, MeasurementPredictor
    >>> model = HapticModel(ForceMapEstimator(), MeasurementPredictor())
    >>> state = model.initial_state(2)
    >>> x = torch.zeros(2, 13)
    >>> with torch.no_grad():
    ...     force_map, state = model.estimate(x, state)
    ...     fc = model.forecast(x, state, torch.zeros(2, 28, 4), horizon_steps=30)
    >>> force_map.shape, fc.force_map.shape, fc.measurements.shape
    (torch.Size([2, 37]), torch.Size([2, 28, 37]), torch.Size([2, 28, 30, 13]))
    >>> state = model.commit(state, fc, torch.tensor([3, 0]))
"""

from __future__ import annotations

import math
import operator
from typing import NamedTuple

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn

from hmpc.keys import (
    ACTION_DIM,
    ESTIMATOR_C,
    ESTIMATOR_H,
    IS_INIT,
    MEAS_DIM,
    PREDICTOR_C,
    PREDICTOR_H,
)

from .estimator import ForceMapEstimator
from .predictor import MeasurementPredictor

__all__ = ["Forecast", "HapticModel"]


class Forecast(NamedTuple):
    """What :meth:`HapticModel.forecast` predicts for B states x K candidate actions."""

    force_map: torch.Tensor
    """(B, K, 37) force map F o G at t + H, newtons."""
    measurements: torch.Tensor
    """(B, K, H, 13) predicted measurements x_{t+1..t+H}."""
    predictor_state: TensorDictBase
    """(B, K) ``{PREDICTOR_H, PREDICTOR_C}`` after G's first decision step (for :meth:`commit`)."""


class HapticModel(nn.Module):
    """F, G and the bookkeeping of their recurrent states.

    The state is a ``TensorDict`` of batch ``(B,)`` with ``ESTIMATOR_H``, ``ESTIMATOR_C``,
    ``PREDICTOR_H``, ``PREDICTOR_C`` (each ``(B, layers, hidden)``) and ``IS_INIT`` ``(B, 1)``.
    Rows whose ``IS_INIT`` is set start a new trial: both recurrent states of those rows are
    zeroed before use, so a controller with independent resets only flips the flag. Methods
    never modify the state they are given; they return a new one.

    F runs every 10 ms (:meth:`estimate`); G once per decision (:meth:`forecast`, then
    :meth:`commit` with the chosen candidate). Wrap planning calls in
    ``torch.inference_mode()`` (as the controller does) or ``torch.no_grad()``.
    """

    def __init__(self, estimator: ForceMapEstimator, predictor: MeasurementPredictor) -> None:
        super().__init__()
        if not isinstance(estimator, ForceMapEstimator):
            raise TypeError(f"estimator must be a ForceMapEstimator, got {type(estimator)}")
        if not isinstance(predictor, MeasurementPredictor):
            raise TypeError(f"predictor must be a MeasurementPredictor, got {type(predictor)}")
        self.estimator = estimator
        self.predictor = predictor
        # Fixed by the architecture; looked up on every call, so computed once.
        f_shape = (estimator.num_layers, estimator.hidden_size)
        g_shape = (predictor.num_layers, predictor.hidden_size)
        self._state_shapes = {
            ESTIMATOR_H: f_shape,
            ESTIMATOR_C: f_shape,
            PREDICTOR_H: g_shape,
            PREDICTOR_C: g_shape,
            IS_INIT: (1,),
        }

    @property
    def device(self) -> torch.device:
        return self.estimator.measurement_normalizer.mean.device

    @property
    def dtype(self) -> torch.dtype:
        return self.estimator.measurement_normalizer.mean.dtype

    def initial_state(self, batch_size: int) -> TensorDict:
        """Zero recurrent states for ``batch_size`` new trials (``IS_INIT`` set)."""
        batch_size = operator.index(batch_size)
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        state = self.estimator.initial_state(batch_size, self.device)
        state.update(self.predictor.initial_state(batch_size, self.device))
        state.set(IS_INIT, torch.ones(batch_size, 1, dtype=torch.bool, device=self.device))
        return state

    def estimate(
        self, measurement: torch.Tensor, state: TensorDictBase
    ) -> tuple[torch.Tensor, TensorDict]:
        """One 100 Hz step of F: ``measurement`` (B, 13) -> force map (B, 37) and the new state."""
        measurement = self._check_tensor("measurement", measurement, (None, MEAS_DIM))
        batch = measurement.shape[0]
        state = self._begin(state, batch)
        force_map, h, c = self.estimator.run(
            measurement.unsqueeze(1),
            state[ESTIMATOR_H].transpose(0, 1).contiguous(),
            state[ESTIMATOR_C].transpose(0, 1).contiguous(),
        )
        state.set(ESTIMATOR_H, h.transpose(0, 1))
        state.set(ESTIMATOR_C, c.transpose(0, 1))
        return force_map[:, 0], state

    def forecast(
        self,
        measurement: torch.Tensor,
        state: TensorDictBase,
        actions: torch.Tensor,
        horizon_steps: int,
    ) -> Forecast:
        """Predict measurements and the force map ``horizon_steps`` env steps ahead.

        All B x K candidates go through G and F in one batch. Beyond G's 20 steps the last
        predicted measurement is fed back with the same action (recursive composition).

        Args:
            measurement: (B, 13) current raw measurement x_t (already given to :meth:`estimate`).
            state: state returned by :meth:`estimate` for x_t.
            actions: (B, K, 4) candidate actions, each held for the whole horizon.
            horizon_steps: H >= 1, in env steps of 10 ms.
        """
        measurement = self._check_tensor("measurement", measurement, (None, MEAS_DIM))
        batch = measurement.shape[0]
        actions = self._check_tensor("actions", actions, (batch, None, ACTION_DIM))
        horizon = _check_horizon(horizon_steps)
        state = self._begin(state, batch)
        k = actions.shape[1]
        n = batch * k
        x = measurement.unsqueeze(1).expand(batch, k, MEAS_DIM).reshape(n, MEAS_DIM)
        a = actions.reshape(n, ACTION_DIM)
        h, c = _per_candidate(state[PREDICTOR_H], k), _per_candidate(state[PREDICTOR_C], k)
        segments, first_state = [], None
        for _ in range(math.ceil(horizon / self.predictor.horizon)):
            segment, h, c = self.predictor.run(x, a, h, c)
            segments.append(segment)
            if first_state is None:  # (layers, B * K, hidden) -> (B, K, layers, hidden)
                layers, _, hidden = h.shape
                first_state = TensorDict(
                    {
                        PREDICTOR_H: h.transpose(0, 1).reshape(batch, k, layers, hidden),
                        PREDICTOR_C: c.transpose(0, 1).reshape(batch, k, layers, hidden),
                    },
                    batch_size=[batch, k],
                )
            x = segment[:, -1]
        measurements = torch.cat(segments, dim=1)[:, :horizon].reshape(batch, k, horizon, MEAS_DIM)
        return Forecast(
            force_map=self._estimate_ahead(measurements, state),
            measurements=measurements,
            predictor_state=first_state,
        )

    def estimate_ahead(self, measurements: torch.Tensor, state: TensorDictBase) -> torch.Tensor:
        """Run copies of F from ``state`` over (B, K, H, 13) measurements; force map at the last.

        This is the F half of :meth:`forecast`, exposed so that other measurement forecasts
        (e.g. baselines) can be scored the same way. Returns (B, K, 37).
        """
        measurements = self._check_tensor(
            "measurements", measurements, (None, None, None, MEAS_DIM)
        )
        return self._estimate_ahead(measurements, self._begin(state, measurements.shape[0]))

    def _estimate_ahead(self, measurements: torch.Tensor, state: TensorDict) -> torch.Tensor:
        batch, k, horizon = measurements.shape[:3]
        force_map, _, _ = self.estimator.run(
            measurements.reshape(batch * k, horizon, MEAS_DIM),
            _per_candidate(state[ESTIMATOR_H], k),
            _per_candidate(state[ESTIMATOR_C], k),
            last_only=True,
        )
        return force_map[:, -1].reshape(batch, k, -1)

    def commit(self, state: TensorDictBase, forecast: Forecast, index: torch.Tensor) -> TensorDict:
        """Keep candidate ``index[b]``'s predictor state for every row b (once per decision)."""
        predictor_state = getattr(forecast, "predictor_state", None)
        if not isinstance(predictor_state, TensorDictBase) or predictor_state.batch_dims != 2:
            raise ValueError(
                f"forecast must be a Forecast with a (B, K) predictor_state, got {type(forecast)}"
            )
        batch, k = predictor_state.batch_size
        state = self._begin(state, batch)
        if not isinstance(index, torch.Tensor) or index.dtype not in (torch.int32, torch.int64):
            raise ValueError("index must be an integer (long) tensor of shape (B,)")
        if index.shape != (batch,):
            raise ValueError(f"index must have shape ({batch},), got {tuple(index.shape)}")
        if ((index < 0) | (index >= k)).any():
            raise ValueError(f"index values must lie in [0, {k}), got {index.tolist()}")
        rows = torch.arange(batch, device=index.device)
        chosen = predictor_state[rows, index]
        state.set(PREDICTOR_H, chosen[PREDICTOR_H])
        state.set(PREDICTOR_C, chosen[PREDICTOR_C])
        return state

    # --- validation and state handling ----------------------------------------------------
    def _check_tensor(
        self, name: str, x: torch.Tensor, shape: tuple[int | None, ...]
    ) -> torch.Tensor:
        if not isinstance(x, torch.Tensor):
            raise ValueError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
        if x.ndim != len(shape) or any(
            s is not None and s != d for s, d in zip(shape, x.shape, strict=True)
        ):
            expected = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
            raise ValueError(f"{name} must have shape {expected}, got {tuple(x.shape)}")
        if 0 in x.shape:
            raise ValueError(f"{name} has an empty dimension: {tuple(x.shape)}")
        if not x.is_floating_point():
            raise ValueError(f"{name} must be floating point, got {x.dtype}")
        reference = self.estimator.measurement_normalizer.mean  # the model's device and dtype
        if x.device != reference.device:
            raise ValueError(f"{name} is on {x.device} but the model is on {reference.device}")
        if not torch.isfinite(x).all():
            raise ValueError(f"{name} contains NaN or inf")
        return x.to(reference.dtype)

    def _begin(self, state: TensorDictBase, batch: int) -> TensorDict:
        """Validate ``state`` and return a shallow copy with ``IS_INIT`` rows reset."""
        if not isinstance(state, TensorDictBase):
            raise ValueError(f"state must be a TensorDict, got {type(state).__name__}")
        if state.batch_size != (batch,):
            raise ValueError(f"state has batch size {tuple(state.batch_size)}, expected ({batch},)")
        out = state.clone(recurse=False)  # other keys a caller keeps in the state survive
        for key, shape in self._state_shapes.items():
            value = out.get(key, None)
            if value is None:
                raise ValueError(f"state is missing key {key!r} (use model.initial_state)")
            if value.shape[1:] != shape:
                raise ValueError(
                    f"state[{key!r}] must have shape ({batch}, {', '.join(map(str, shape))}), "
                    f"got {tuple(value.shape)}"
                )
        is_init = out[IS_INIT]
        if is_init.any():
            reset = is_init.view(batch, 1, 1)
            for key in (ESTIMATOR_H, ESTIMATOR_C, PREDICTOR_H, PREDICTOR_C):
                out.set(key, torch.where(reset, torch.zeros_like(out[key]), out[key]))
            out.set(IS_INIT, torch.zeros_like(is_init))
        return out


def _per_candidate(x: torch.Tensor, k: int) -> torch.Tensor:
    """(B, layers, hidden) tensordict layout -> (layers, B * K, hidden), nn.LSTM's layout."""
    layers_first = x.transpose(0, 1)
    layers, batch, hidden = layers_first.shape
    return layers_first.unsqueeze(2).expand(layers, batch, k, hidden).reshape(layers, -1, hidden)


def _check_horizon(horizon_steps: int) -> int:
    if isinstance(horizon_steps, bool):
        raise ValueError("horizon_steps must be an int >= 1, got a bool")
    try:
        horizon = operator.index(horizon_steps)
    except TypeError:
        raise ValueError(
            f"horizon_steps must be an int >= 1, got {type(horizon_steps).__name__}"
        ) from None
    if horizon < 1:
        raise ValueError(f"horizon_steps must be >= 1, got {horizon}")
    return horizon
