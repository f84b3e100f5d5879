"""Predictor G: (measurement x_t, held action a) -> next 20 measurements x_{t+1..t+20}.

Runs once per decision step (5 Hz): its LSTM state advances by one step per decision, so a
trial of T env steps is a sequence of T / 20 predictor steps. The head predicts, for every
future step k and channel c, the normalised change ``(x_{t+k} - x_t - mean_kc) / std_kc``
(statistics of the training split); de-normalising and adding ``x_t`` gives the measurements.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from hmpc.keys import ACTION, IS_INIT, MEASUREMENT, PREDICTED_MEASUREMENTS
    >>> from hmpc.modules import MeasurementPredictor
    >>> g = MeasurementPredictor()
    >>> td = TensorDict({MEASUREMENT: torch.randn(4, 13), ACTION: torch.randn(4, 4),
    ...                  IS_INIT: torch.ones(4, 1, dtype=torch.bool)}, batch_size=[4])
    >>> g(td)[PREDICTED_MEASUREMENTS].shape
    torch.Size([4, 20, 13])
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import LSTMModule

from hmpc.keys import (
    ACTION,
    ACTION_DIM,
    IS_INIT,
    MEAS_DIM,
    MEASUREMENT,
    PREDICTED_MEASUREMENTS,
    PREDICTOR_C,
    PREDICTOR_H,
    STEPS_PER_DECISION,
)

from .lstm_step import lstm_step
from .normalization import Normalizer

__all__ = ["DELTA_NORMALIZED", "MeasurementPredictor"]

# Head output: normalised change of each future measurement relative to x_t (training target).
DELTA_NORMALIZED = "measurement_delta_normalized"
_INPUT = "predictor_input"
_FEATURES = "predictor_features"


class _PredictorInput(nn.Module):
    def __init__(self, measurement_normalizer: Normalizer, action_normalizer: Normalizer) -> None:
        super().__init__()
        self.measurement_normalizer = measurement_normalizer
        self.action_normalizer = action_normalizer

    def forward(self, measurement: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return torch.cat(
            [self.measurement_normalizer(measurement), self.action_normalizer(action)], dim=-1
        )


class _AddDelta(nn.Module):
    def __init__(self, delta_normalizer: Normalizer) -> None:
        super().__init__()
        self.delta_normalizer = delta_normalizer

    def forward(self, measurement: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        return measurement.unsqueeze(-2) + self.delta_normalizer.denormalize(delta)


class MeasurementPredictor(TensorDictSequential):
    """Recurrent predictor G: ``(measurement, action)`` -> ``predicted_measurements`` (20, 13).

    Args:
        measurement_normalizer: statistics of the training measurements (identity if omitted).
        action_normalizer: statistics of the training actions (identity if omitted).
        delta_normalizer: statistics of ``x_{t+k} - x_t``, feature shape ``(horizon, 13)``.
        hidden_size: LSTM cells per layer (paper: 50).
        num_layers: stacked LSTM layers (paper: 3).
        horizon: measurements predicted per decision step (paper: 20).
        dropout: dropout between the LSTM layers while training (none at inference).

    Reads ``MEASUREMENT``, ``ACTION``, ``IS_INIT`` and optionally ``PREDICTOR_H``/``PREDICTOR_C``;
    writes ``PREDICTED_MEASUREMENTS``, ``DELTA_NORMALIZED`` and ``("next", PREDICTOR_H/C)``.
    The head starts at zero, i.e. an untrained predictor forecasts the mean training change.
    """

    kind = "predictor"

    def __init__(
        self,
        measurement_normalizer: Normalizer | None = None,
        action_normalizer: Normalizer | None = None,
        delta_normalizer: Normalizer | None = None,
        hidden_size: int = 50,
        num_layers: int = 3,
        horizon: int = STEPS_PER_DECISION,
        dropout: float = 0.0,
    ) -> None:
        measurement_normalizer = measurement_normalizer or Normalizer(MEAS_DIM)
        action_normalizer = action_normalizer or Normalizer(ACTION_DIM)
        delta_normalizer = delta_normalizer or Normalizer((horizon, MEAS_DIM))
        measurement_normalizer.check_feature_shape("measurement", (MEAS_DIM,))
        action_normalizer.check_feature_shape("action", (ACTION_DIM,))
        delta_normalizer.check_feature_shape("delta", (horizon, MEAS_DIM))
        head = nn.Linear(hidden_size, horizon * MEAS_DIM)
        nn.init.zeros_(head.weight)
        nn.init.zeros_(head.bias)
        lstm = LSTMModule(
            input_size=MEAS_DIM + ACTION_DIM,
            hidden_size=hidden_size,
            num_layers=num_layers,
            dropout=dropout,
            in_keys=[_INPUT, PREDICTOR_H, PREDICTOR_C, IS_INIT],
            out_keys=[_FEATURES, ("next", PREDICTOR_H), ("next", PREDICTOR_C)],
        )
        super().__init__(
            TensorDictModule(
                _PredictorInput(measurement_normalizer, action_normalizer),
                in_keys=[MEASUREMENT, ACTION],
                out_keys=[_INPUT],
            ),
            lstm,
            TensorDictModule(
                nn.Sequential(head, nn.Unflatten(-1, (horizon, MEAS_DIM))),
                in_keys=[_FEATURES],
                out_keys=[DELTA_NORMALIZED],
            ),
            TensorDictModule(
                _AddDelta(delta_normalizer),
                in_keys=[MEASUREMENT, DELTA_NORMALIZED],
                out_keys=[PREDICTED_MEASUREMENTS],
            ),
        )
        self.hidden_size = hidden_size
        self.num_layers = num_layers
        self.horizon = horizon
        self.dropout = dropout

    @property
    def measurement_normalizer(self) -> Normalizer:
        return self.module[0].module.measurement_normalizer

    @property
    def action_normalizer(self) -> Normalizer:
        return self.module[0].module.action_normalizer

    @property
    def delta_normalizer(self) -> Normalizer:
        return self.module[3].module.delta_normalizer

    @property
    def config(self) -> dict:
        """Architecture, enough to rebuild the module (see :mod:`hmpc.modules.checkpoint`)."""
        return {
            "measurement_dim": MEAS_DIM,
            "action_dim": ACTION_DIM,
            "hidden_size": self.hidden_size,
            "num_layers": self.num_layers,
            "horizon": self.horizon,
            "dropout": self.dropout,
        }

    def normalizers(self) -> dict[str, Normalizer]:
        return {
            "measurement": self.measurement_normalizer,
            "action": self.action_normalizer,
            "delta": self.delta_normalizer,
        }

    @classmethod
    def from_config(cls, config: dict, normalizers: dict[str, Normalizer]) -> MeasurementPredictor:
        return cls(
            normalizers["measurement"],
            normalizers["action"],
            normalizers["delta"],
            hidden_size=config["hidden_size"],
            num_layers=config["num_layers"],
            horizon=config["horizon"],
            dropout=config.get("dropout", 0.0),  # absent from checkpoints made before it existed
        )

    def run(
        self, measurement: torch.Tensor, action: torch.Tensor, h: torch.Tensor, c: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One decision step on plain tensors, for the planner's inner loop.

        The same weights as the tensordict path (a test checks both give the same numbers)
        without its per-call overhead, which dominates at the planner's small batches. It is an
        inference path: it never applies ``dropout``, which ``nn.LSTM`` does while training.

        Args:
            measurement: (N, 13) raw measurement x_t.
            action: (N, 4) action held for the next ``horizon`` steps.
            h, c: (layers, N, hidden) recurrent state (nn.LSTM's layout).

        Returns:
            Predicted measurements (N, horizon, 13) and the advanced state (h, c).
        """
        x = self.module[0].module(measurement, action)
        features, h, c = lstm_step(self.module[1].lstm, x, h, c)
        delta = self.module[2].module(features)
        return self.module[3].module(measurement, delta), h, c

    def initial_state(self, batch_size: int, device: torch.device | None = None) -> TensorDict:
        """Zero recurrent state ``{PREDICTOR_H, PREDICTOR_C}``, each ``(B, layers, hidden)``."""
        shape = (batch_size, self.num_layers, self.hidden_size)
        device = device or self.measurement_normalizer.mean.device
        return TensorDict(
            {
                PREDICTOR_H: torch.zeros(shape, device=device),
                PREDICTOR_C: torch.zeros(shape, device=device),
            },
            batch_size=[batch_size],
            device=device,
        )
