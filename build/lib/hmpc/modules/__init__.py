"""Learned models: estimator F, predictor G, their composition, normalisation, checkpoints.

Nothing here knows about the simulator: inputs are measurement/action tensors (hmpc.keys).
"""

from .checkpoint import (
    CHECKPOINT_FORMAT,
    checkpoint_payload,
    load_checkpoint,
    load_haptic_model,
    module_from_payload,
    read_checkpoint,
    save_checkpoint,
)
from .estimator import FORCE_MAP_NORMALIZED, ForceMapEstimator
from .haptic_model import Forecast, HapticModel
from .normalization import Normalizer
from .predictor import DELTA_NORMALIZED, MeasurementPredictor

__all__ = [
    "CHECKPOINT_FORMAT",
    "DELTA_NORMALIZED",
    "FORCE_MAP_NORMALIZED",
    "Forecast",
    "ForceMapEstimator",
    "HapticModel",
    "MeasurementPredictor",
    "Normalizer",
    "checkpoint_payload",
    "load_checkpoint",
    "load_haptic_model",
    "module_from_payload",
    "read_checkpoint",
    "save_checkpoint",
]
