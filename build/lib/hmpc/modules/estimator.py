"""Estimator F: haptic measurements at 100 Hz -> force map on the arm (37 taxels, newtons).

A TorchRL module stack: normalise ``measurement`` -> 3 x 50 LSTM -> linear head (normalised
force map) -> de-normalise and clamp at 0 N. The recurrent state lives in the tensordict under
``ESTIMATOR_H`` / ``ESTIMATOR_C`` and the LSTM writes the advanced state under
``("next", key)``, as torchrl's :class:`~torchrl.modules.LSTMModule` does.

Step mode (default) consumes one measurement per call; sequence mode
(``with torchrl.modules.set_recurrent_mode(True):`` on a ``(B, T)`` tensordict) consumes whole
trials and gives the same numbers.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from hmpc.keys import FORCE_MAP, IS_INIT, MEASUREMENT
    >>> from hmpc.modules import ForceMapEstimator
    >>> f = ForceMapEstimator()
    >>> td = TensorDict({MEASUREMENT: torch.randn(4, 13),
    ...                  IS_INIT: torch.ones(4, 1, dtype=torch.bool)}, batch_size=[4])
    >>> out = f(td)
    >>> out[FORCE_MAP].shape, bool((out[FORCE_MAP] >= 0).all())
    (torch.Size([4, 37]), True)
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import LSTMModule

from hmpc.keys import ESTIMATOR_C, ESTIMATOR_H, FORCE_MAP, IS_INIT, MEAS_DIM, MEASUREMENT, N_TAXELS

from .lstm_step import lstm_step
from .normalization import Normalizer

__all__ = ["FORCE_MAP_NORMALIZED", "ForceMapEstimator"]

# Head output before de-normalisation and clamping: the training loss reads this key so that
# clamped (negative) predictions still receive gradients.
FORCE_MAP_NORMALIZED = "force_map_normalized"
_INPUT = "estimator_input"
_FEATURES = "estimator_features"


class _NonNegativeForces(nn.Module):
    """De-normalise the head output to newtons and clamp at 0 (taxel forces are magnitudes)."""

    def __init__(self, normalizer: Normalizer) -> None:
        super().__init__()
        self.normalizer = normalizer

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        return self.normalizer.denormalize(y).clamp_min(0.0)


class ForceMapEstimator(TensorDictSequential):
    """Recurrent estimator F: ``measurement`` (13) -> ``force_map`` (37, N, >= 0).

    Args:
        measurement_normalizer: statistics of the training measurements (identity if omitted).
        force_map_normalizer: statistics of the training force maps (identity if omitted).
        hidden_size: LSTM cells per layer (paper: 50).
        num_layers: stacked LSTM layers (paper: 3).

    Reads ``MEASUREMENT``, ``IS_INIT`` and optionally ``ESTIMATOR_H``/``ESTIMATOR_C`` (zeros when
    absent); writes ``FORCE_MAP``, ``FORCE_MAP_NORMALIZED`` and ``("next", ESTIMATOR_H/C)``.
    """

    kind = "estimator"

    def __init__(
        self,
        measurement_normalizer: Normalizer | None = None,
        force_map_normalizer: Normalizer | None = None,
        hidden_size: int = 50,
        num_layers: int = 3,
    ) -> None:
        measurement_normalizer = measurement_normalizer or Normalizer(MEAS_DIM)
        force_map_normalizer = force_map_normalizer or Normalizer(N_TAXELS)
        measurement_normalizer.check_feature_shape("measurement", (MEAS_DIM,))
        force_map_normalizer.check_feature_shape("force_map", (N_TAXELS,))
        lstm = LSTMModule(
            input_size=MEAS_DIM,
            hidden_size=hidden_size,
            num_layers=num_layers,
            in_keys=[_INPUT, ESTIMATOR_H, ESTIMATOR_C, IS_INIT],
            out_keys=[_FEATURES, ("next", ESTIMATOR_H), ("next", ESTIMATOR_C)],
        )
        super().__init__(
            TensorDictModule(measurement_normalizer, in_keys=[MEASUREMENT], out_keys=[_INPUT]),
            lstm,
            TensorDictModule(
                nn.Linear(hidden_size, N_TAXELS),
                in_keys=[_FEATURES],
                out_keys=[FORCE_MAP_NORMALIZED],
            ),
            TensorDictModule(
                _NonNegativeForces(force_map_normalizer),
                in_keys=[FORCE_MAP_NORMALIZED],
                out_keys=[FORCE_MAP],
            ),
        )
        self.hidden_size = hidden_size
        self.num_layers = num_layers

    @property
    def measurement_normalizer(self) -> Normalizer:
        return self.module[0].module

    @property
    def force_map_normalizer(self) -> Normalizer:
        return self.module[3].module.normalizer

    @property
    def config(self) -> dict:
        """Architecture, enough to rebuild the module (see :mod:`hmpc.modules.checkpoint`)."""
        return {
            "measurement_dim": MEAS_DIM,
            "n_taxels": N_TAXELS,
            "hidden_size": self.hidden_size,
            "num_layers": self.num_layers,
        }

    def normalizers(self) -> dict[str, Normalizer]:
        return {"measurement": self.measurement_normalizer, "force_map": self.force_map_normalizer}

    @classmethod
    def from_config(cls, config: dict, normalizers: dict[str, Normalizer]) -> ForceMapEstimator:
        return cls(
            normalizers["measurement"],
            normalizers["force_map"],
            hidden_size=config["hidden_size"],
            num_layers=config["num_layers"],
        )

    def run(
        self,
        measurements: torch.Tensor,
        h: torch.Tensor,
        c: torch.Tensor,
        last_only: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The same computation on plain tensors, for the control loop (the 100 Hz step and the
        planner's inner loop).

        The tensordict path costs ~10x the LSTM itself at the planner's small batches; this
        one calls the same submodules directly (a test checks both give the same numbers).

        Args:
            measurements: (N, T, 13) raw measurements.
            h, c: (layers, N, hidden) recurrent state before the first measurement (nn.LSTM's
                layout, not the tensordict's).
            last_only: map only the last step (the planner's F o G reads nothing else).

        Returns:
            The force map (N, T, 37), or (N, 1, 37) with ``last_only``, and the state (h, c)
            after the last measurement.
        """
        lstm, x = self.module[1].lstm, self.measurement_normalizer(measurements)
        if x.shape[1] == 1:  # the 100 Hz step: the written-out step is ~2x faster than nn.LSTM
            features, h, c = lstm_step(lstm, x[:, 0], h, c)
            features = features.unsqueeze(1)
        else:
            features, (h, c) = lstm(x, (h, c))
        if last_only:
            features = features[:, -1:]
        return self.module[3].module(self.module[2].module(features)), h, c

    def initial_state(self, batch_size: int, device: torch.device | None = None) -> TensorDict:
        """Zero recurrent state ``{ESTIMATOR_H, ESTIMATOR_C}``, each ``(B, layers, hidden)``."""
        shape = (batch_size, self.num_layers, self.hidden_size)
        device = device or self.measurement_normalizer.mean.device
        return TensorDict(
            {
                ESTIMATOR_H: torch.zeros(shape, device=device),
                ESTIMATOR_C: torch.zeros(shape, device=device),
            },
            batch_size=[batch_size],
            device=device,
        )
