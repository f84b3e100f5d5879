"""The simulator parameters a system identification fits, and their normalised search space.

Each parameter is a `GarmentConfig` material field (`garment.MATERIAL_FIELDS`) with bounds and a
scale. CMA-ES searches the unit cube: coordinate ``u`` in [0, 1] maps to ``low + u (high - low)``
on a ``linear`` scale and to ``low (high / low) ** u`` on a ``log`` scale (stiffnesses, damping:
a factor 2 up weighs as much as a factor 2 down). The value is either the field itself
(``mode: absolute``) or a factor on the replay garment's default (``mode: factor``).

Example:
    >>> space = ParameterSpace.from_config({
    ...     "friction": {"low": 0.2, "high": 1.2, "scale": "linear", "mode": "absolute"},
    ...     "damping": {"low": 0.25, "high": 4.0, "scale": "log", "mode": "factor"},
    ... })
    >>> space.to_values([0.5, 0.5])
    {'friction': 0.7, 'damping': 1.0}
    >>> space.to_unit(space.to_values([0.25, 0.75])).round(6).tolist()
    [0.25, 0.75]
    >>> g = space.garment(GarmentConfig(damping=2.0), {"friction": 0.6, "damping": 1.5})
    >>> g.friction, g.damping
    (0.6, 3.0)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmpc.config import UserError
from hmpc.envs.dressing.garment import MATERIAL_FIELDS, GarmentConfig

SCALES = ("linear", "log")
MODES = ("absolute", "factor")
PARAMETER_KEYS = {"low", "high", "scale", "mode"}


@dataclass(frozen=True)
class Parameter:
    """One fitted garment field: ``value = map(u)`` for ``u`` in [0, 1] (module doc)."""

    name: str
    low: float
    high: float
    scale: str = "linear"
    mode: str = "absolute"

    def __post_init__(self) -> None:
        where = f"sysid.parameters.{self.name}"
        if self.name not in MATERIAL_FIELDS:
            raise UserError(
                f"{where}: not a garment material field; expected one of {MATERIAL_FIELDS}"
            )
        if self.scale not in SCALES:
            raise UserError(f"{where}.scale must be one of {SCALES}, got {self.scale!r}")
        if self.mode not in MODES:
            raise UserError(f"{where}.mode must be one of {MODES}, got {self.mode!r}")
        if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low < self.high):
            raise UserError(f"{where}: need finite low < high, got [{self.low}, {self.high}]")
        if self.scale == "log" and self.low <= 0:
            raise UserError(f"{where}: a log scale needs low > 0, got {self.low}")

    def to_value(self, u: float) -> float:
        u = min(max(float(u), 0.0), 1.0)
        if self.scale == "log":
            return self.low * (self.high / self.low) ** u
        return self.low + u * (self.high - self.low)

    def to_unit(self, value: float) -> float:
        if self.scale == "log":
            return math.log(value / self.low) / math.log(self.high / self.low)
        return (value - self.low) / (self.high - self.low)

    def field_value(self, value: float, base: GarmentConfig) -> float:
        """The GarmentConfig field for a parameter value (a factor multiplies ``base``'s)."""
        return value * getattr(base, self.name) if self.mode == "factor" else value

    def value_of(self, garment: GarmentConfig, base: GarmentConfig) -> float:
        """The parameter value a garment has (the inverse of :meth:`field_value`)."""
        field = getattr(garment, self.name)
        return field / getattr(base, self.name) if self.mode == "factor" else field


class ParameterSpace:
    """The fitted parameters, in recipe order: unit cube <-> values <-> garments."""

    def __init__(self, parameters: Sequence[Parameter]) -> None:
        if not parameters:
            raise UserError("sysid.parameters: declare at least one parameter")
        self.parameters = list(parameters)
        self.names = [p.name for p in self.parameters]

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> ParameterSpace:
        if not isinstance(config, Mapping):
            raise UserError("sysid.parameters must map field names to {low, high, scale, mode}")
        parameters = []
        for name, spec in config.items():
            if not isinstance(spec, Mapping) or not {"low", "high"} <= set(spec):
                raise UserError(f"sysid.parameters.{name} needs low and high")
            unknown = set(spec) - PARAMETER_KEYS
            if unknown:
                raise UserError(
                    f"sysid.parameters.{name}: unknown key(s) {sorted(unknown)}; "
                    f"expected some of {sorted(PARAMETER_KEYS)}"
                )
            try:
                low, high = float(spec["low"]), float(spec["high"])
            except (TypeError, ValueError):
                raise UserError(f"sysid.parameters.{name}: low and high must be numbers") from None
            scale, mode = spec.get("scale", "linear"), spec.get("mode", "absolute")
            parameters.append(Parameter(name, low, high, scale, mode))
        return cls(parameters)

    def __len__(self) -> int:
        return len(self.parameters)

    def to_values(self, u: Sequence[float]) -> dict[str, float]:
        """{name: value} for a point of the unit cube (clipped to it)."""
        return {p.name: p.to_value(x) for p, x in zip(self.parameters, u, strict=True)}

    def to_unit(self, values: Mapping[str, float]) -> np.ndarray:
        """The unit-cube point of ``{name: value}`` (every parameter must be given)."""
        missing = set(self.names) - set(values)
        if missing:
            raise UserError(f"sysid: no value for parameter(s) {sorted(missing)}")
        return np.array([p.to_unit(float(values[p.name])) for p in self.parameters])

    def garment(self, base: GarmentConfig, values: Mapping[str, float]) -> GarmentConfig:
        """``base`` with the fitted fields set from ``values`` (factors multiply ``base``)."""
        fields = {p.name: p.field_value(float(values[p.name]), base) for p in self.parameters}
        return dataclasses.replace(base, **fields)

    def values_of(self, garment: GarmentConfig, base: GarmentConfig) -> dict[str, float]:
        """The parameter values of ``garment`` relative to ``base`` (absolute or factor)."""
        return {p.name: p.value_of(garment, base) for p in self.parameters}


__all__ = ["MODES", "SCALES", "Parameter", "ParameterSpace"]
