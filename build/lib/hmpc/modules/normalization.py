"""Per-feature normalisation fitted on a training split.

Example:
    >>> import torch
    >>> from hmpc.modules import Normalizer
    >>> data = torch.randn(100, 20, 13) * 3.0 + 1.0  # (trials, steps, features)
    >>> norm = Normalizer.from_data(data, feature_shape=(13,))
    >>> y = norm(data)
    >>> bool(torch.allclose(norm.denormalize(y), data, atol=1e-5))
    True
    >>> restored = Normalizer.from_state(norm.state())
    >>> bool(torch.equal(restored.mean, norm.mean) and torch.equal(restored.std, norm.std))
    True
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

__all__ = ["Normalizer"]


class Normalizer(nn.Module):
    """Affine map ``y = (x - mean) / std`` with one ``mean``/``std`` per feature.

    The statistics are non-persistent buffers: they follow ``.to(device)`` but are not part of
    ``state_dict()``. Checkpoints store them explicitly through :meth:`state` /
    :meth:`from_state`, so a model's weights and its data statistics are saved side by side and
    the round trip is exact (float32 tensors are stored as is).

    Args:
        feature_shape: shape of one sample's features, e.g. ``(13,)`` or ``(20, 13)``.
        std_floor: smallest standard deviation allowed; features that never vary in the
            training split would otherwise blow up (in the units of the feature).

    A freshly constructed normaliser is the identity (mean 0, std 1).
    """

    def __init__(self, feature_shape: int | Sequence[int], std_floor: float = 1e-3) -> None:
        super().__init__()
        shape = (feature_shape,) if isinstance(feature_shape, int) else tuple(feature_shape)
        if std_floor <= 0:
            raise ValueError(f"std_floor must be > 0, got {std_floor}")
        self.std_floor = float(std_floor)
        self.register_buffer("mean", torch.zeros(shape), persistent=False)
        self.register_buffer("std", torch.ones(shape), persistent=False)

    @property
    def feature_shape(self) -> tuple[int, ...]:
        return tuple(self.mean.shape)

    @classmethod
    def from_data(
        cls, data: torch.Tensor, feature_shape: int | Sequence[int], std_floor: float = 1e-3
    ) -> Normalizer:
        """Fit mean and std over the leading dimensions of ``data`` ``(..., *feature_shape)``.

        Raises ``ValueError`` if the data hold NaN/inf, has the wrong trailing shape or fewer
        than two samples.
        """
        norm = cls(feature_shape, std_floor)
        shape = norm.feature_shape
        if tuple(data.shape[data.ndim - len(shape) :]) != shape:
            raise ValueError(
                f"data of shape {tuple(data.shape)} does not end with feature shape {shape}"
            )
        flat = data.reshape(-1, *shape).to(torch.float64)
        if flat.shape[0] < 2:
            raise ValueError(f"need at least 2 samples to fit a Normalizer, got {flat.shape[0]}")
        if not torch.isfinite(flat).all():
            raise ValueError("cannot fit a Normalizer on data containing NaN or inf")
        # float64 accumulation: millions of samples in float32 lose digits in the variance.
        norm.mean.copy_(flat.mean(0))
        norm.std.copy_(flat.std(0, correction=0).clamp_min(std_floor))
        return norm

    def check_feature_shape(self, name: str, expected: tuple[int, ...]) -> None:
        """Raise ``ValueError`` naming ``name`` if this normaliser is not for ``expected``."""
        if self.feature_shape != tuple(expected):
            raise ValueError(
                f"{name} normalizer has feature shape {self.feature_shape}, expected {expected}"
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.normalize(x)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def denormalize(self, y: torch.Tensor) -> torch.Tensor:
        return y * self.std + self.mean

    def state(self) -> dict:
        """Plain dict (CPU tensors and floats) for a checkpoint."""
        return {"mean": self.mean.cpu(), "std": self.std.cpu(), "std_floor": self.std_floor}

    @classmethod
    def from_state(cls, state: dict) -> Normalizer:
        """Inverse of :meth:`state`; validates shapes and values."""
        missing = {"mean", "std", "std_floor"} - set(state)
        if missing:
            raise ValueError(f"normalizer state is missing {sorted(missing)}")
        mean, std = state["mean"], state["std"]
        if mean.shape != std.shape:
            raise ValueError(f"normalizer mean {tuple(mean.shape)} and std {tuple(std.shape)}")
        if not (torch.isfinite(mean).all() and torch.isfinite(std).all() and (std > 0).all()):
            raise ValueError("normalizer state holds NaN/inf or a non-positive std")
        norm = cls(tuple(mean.shape), state["std_floor"])
        norm.mean.copy_(mean)
        norm.std.copy_(std)
        return norm

    def extra_repr(self) -> str:
        return f"feature_shape={self.feature_shape}, std_floor={self.std_floor}"
