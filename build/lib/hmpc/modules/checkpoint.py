"""Checkpoint files: one small ``torch.save`` file per trained model.

A checkpoint is a dict of plain types and tensors (readable with ``weights_only=True``)::

    format               "hmpc.modules.checkpoint/1"
    kind                 "estimator" | "predictor"
    config               architecture (module.config): sizes, layers, horizon
    state_dict           learned weights
    normalizers          {name: Normalizer.state()} fitted on the training split
    recipe               the training recipe dict that produced the weights
    dataset_fingerprint  string identifying the training data (see hmpc.train)

Example:
    >>> import tempfile, pathlib
    >>> from hmpc.modules import ForceMapEstimator, load_checkpoint, save_checkpoint
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "estimator.pt"
    >>> _ = save_checkpoint(path, ForceMapEstimator(), recipe={"lr": 1e-3})
    >>> type(load_checkpoint(path, kind="estimator")).__name__
    'ForceMapEstimator'
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from hmpc.config import UserError
from hmpc.keys import ACTION_DIM, MEAS_DIM, N_TAXELS

from .estimator import ForceMapEstimator
from .haptic_model import HapticModel
from .normalization import Normalizer
from .predictor import MeasurementPredictor

__all__ = [
    "CHECKPOINT_FORMAT",
    "checkpoint_payload",
    "load_checkpoint",
    "load_haptic_model",
    "module_from_payload",
    "read_checkpoint",
    "save_checkpoint",
]

CHECKPOINT_FORMAT = "hmpc.modules.checkpoint/1"
_CLASSES: dict[str, type[ForceMapEstimator] | type[MeasurementPredictor]] = {
    ForceMapEstimator.kind: ForceMapEstimator,
    MeasurementPredictor.kind: MeasurementPredictor,
}
# Sizes a checkpoint must agree on with this build (hmpc.keys) to be usable at all.
_IO_SIZES = {"measurement_dim": MEAS_DIM, "n_taxels": N_TAXELS, "action_dim": ACTION_DIM}
_FIELDS = ("format", "kind", "config", "state_dict", "normalizers", "recipe", "dataset_fingerprint")

Model = ForceMapEstimator | MeasurementPredictor


def checkpoint_payload(
    module: Model, recipe: dict | None = None, dataset_fingerprint: str = ""
) -> dict:
    """The dict :func:`save_checkpoint` writes (also embedded in training-resume files)."""
    if not isinstance(module, tuple(_CLASSES.values())):
        raise TypeError(f"cannot checkpoint a {type(module).__name__}")
    return {
        "format": CHECKPOINT_FORMAT,
        "kind": module.kind,
        "config": dict(module.config),
        "state_dict": {k: v.detach().cpu() for k, v in module.state_dict().items()},
        "normalizers": {name: n.state() for name, n in module.normalizers().items()},
        "recipe": dict(recipe or {}),
        "dataset_fingerprint": str(dataset_fingerprint),
    }


def save_checkpoint(
    path: str | Path, module: Model, *, recipe: dict | None = None, dataset_fingerprint: str = ""
) -> Path:
    """Write ``module`` to ``path`` atomically (a crash never leaves a half-written file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(checkpoint_payload(module, recipe, dataset_fingerprint), tmp)
    os.replace(tmp, path)
    return path


def read_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """Load and check the checkpoint dict without building a module (recipe, fingerprint...)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"no checkpoint at {path}")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # torch raises OSError, RuntimeError, UnpicklingError, EOFError...
        raise UserError(
            f"{path}: cannot read the checkpoint, the file is truncated or corrupt "
            f"({type(err).__name__})"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise UserError(f"{path} is not an hmpc checkpoint (format {CHECKPOINT_FORMAT})")
    missing = [f for f in _FIELDS if f not in payload]
    if missing:
        raise UserError(f"checkpoint {path} is missing fields {missing}")
    return payload


def module_from_payload(payload: dict, kind: str | None = None) -> Model:
    """Build the module a checkpoint dict describes; ``ValueError`` on any mismatch."""
    found = payload["kind"]
    if found not in _CLASSES:
        raise ValueError(f"unknown checkpoint kind {found!r}; expected one of {sorted(_CLASSES)}")
    if kind is not None and found != kind:
        raise ValueError(f"expected a {kind} checkpoint, got a {found} checkpoint")
    config = payload["config"]
    for key, size in _IO_SIZES.items():
        if key in config and config[key] != size:
            raise ValueError(
                f"{found} checkpoint has {key}={config[key]} but this build uses {size} "
                "(hmpc.keys): input/output size mismatch"
            )
    cls = _CLASSES[found]
    try:
        normalizers = {k: Normalizer.from_state(v) for k, v in payload["normalizers"].items()}
        module = cls.from_config(config, normalizers)
    except KeyError as err:
        raise ValueError(f"{found} checkpoint lacks config/normalizer entry {err}") from None
    try:
        module.load_state_dict(payload["state_dict"], strict=True)
    except RuntimeError as err:
        raise ValueError(
            f"{found} checkpoint weights do not match the architecture {config}: {err}"
        ) from None
    return module


def load_checkpoint(
    path: str | Path, kind: str | None = None, map_location: str | torch.device = "cpu"
) -> Model:
    """One call from a file to a ready module in eval mode (``kind`` guards against mix-ups)."""
    try:
        module = module_from_payload(read_checkpoint(path, map_location), kind)
    except UserError:
        raise
    except ValueError as err:  # the file holds the wrong kind of model, or a mismatched one
        raise UserError(f"{path}: {err}") from None
    return module.to(map_location).eval()


def load_haptic_model(
    estimator_path: str | Path,
    predictor_path: str | Path,
    map_location: str | torch.device = "cpu",
) -> HapticModel:
    """Load an estimator and a predictor checkpoint into a :class:`HapticModel` (eval mode)."""
    estimator = load_checkpoint(estimator_path, ForceMapEstimator.kind, map_location)
    predictor = load_checkpoint(predictor_path, MeasurementPredictor.kind, map_location)
    return HapticModel(estimator, predictor).eval()
