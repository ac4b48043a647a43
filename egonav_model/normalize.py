"""Per-channel normalisation of states and latents, fitted on the training split only.

Saved as a plain dict of lists (JSON) in the run and in every checkpoint, so that a predictor
de-normalises with exactly the statistics the model was trained on.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray
from torch import Tensor

from .errors import CheckpointError, ShapeError

__all__ = ["NORMALIZER_MODES", "Normalizer"]

NORMALIZER_MODES = ("standard", "minmax")


@dataclass(frozen=True)
class Normalizer:
    """x_normalised = (x - offset) / scale, channel-wise over the last axis.

    `standard`: offset the mean, scale the standard deviation (unit variance);
    `minmax`: offset the mid-range, scale half the range (values in [-1, 1]).
    A channel that does not vary gets scale 1 (it is only shifted).
    """

    mode: str
    offset: tuple[float, ...]
    scale: tuple[float, ...]

    def __post_init__(self) -> None:
        if self.mode not in NORMALIZER_MODES:
            raise ShapeError(
                f"normaliser mode must be one of {', '.join(NORMALIZER_MODES)}, got {self.mode!r}"
            )
        if len(self.offset) != len(self.scale) or not self.offset:
            raise ShapeError(
                f"normaliser needs as many offsets as scales (>= 1), got {len(self.offset)} "
                f"and {len(self.scale)}"
            )
        vals = np.asarray([*self.offset, *self.scale], dtype=np.float64)
        if not np.isfinite(vals).all() or min(self.scale) <= 0:
            raise ShapeError("normaliser offsets must be finite and scales finite and positive")

    @property
    def channels(self) -> int:
        return len(self.offset)

    @classmethod
    def fit(cls, data: ArrayLike, mode: str = "standard", eps: float = 1e-6) -> Normalizer:
        """Statistics over every axis but the last: data (..., C)."""
        arr = np.asarray(data, dtype=np.float64)
        if arr.ndim < 1 or arr.size == 0:
            raise ShapeError(f"cannot fit a normaliser on an empty array of shape {arr.shape}")
        flat = arr.reshape(-1, arr.shape[-1])
        if not np.isfinite(flat).all():
            bad = int(np.argwhere(~np.isfinite(flat))[0, 0])
            raise ShapeError(f"cannot fit a normaliser: row {bad} holds NaN or infinity")
        if mode == "standard":
            offset, scale = flat.mean(axis=0), flat.std(axis=0)
        elif mode == "minmax":
            lo, hi = flat.min(axis=0), flat.max(axis=0)
            offset, scale = (hi + lo) / 2, (hi - lo) / 2
        else:
            raise ShapeError(
                f"normaliser mode must be one of {', '.join(NORMALIZER_MODES)}, got {mode!r}"
            )
        scale = np.where(scale > eps, scale, 1.0)
        return cls(mode, tuple(map(float, offset)), tuple(map(float, scale)))

    @classmethod
    def identity(cls, channels: int) -> Normalizer:
        return cls("standard", (0.0,) * channels, (1.0,) * channels)

    def _check(self, channels: int) -> None:
        if channels != self.channels:
            raise ShapeError(
                f"the normaliser has {self.channels} channels, the data's last axis {channels}"
            )

    def normalize(self, x: NDArray[np.floating[Any]]) -> NDArray[np.float64]:
        """(..., C) array -> normalised (..., C) float64."""
        self._check(x.shape[-1])
        return (np.asarray(x, np.float64) - np.asarray(self.offset)) / np.asarray(self.scale)

    def denormalize(self, x: NDArray[np.floating[Any]]) -> NDArray[np.float64]:
        self._check(x.shape[-1])
        return np.asarray(x, np.float64) * np.asarray(self.scale) + np.asarray(self.offset)

    def tensors(self, device: torch.device | str = "cpu") -> tuple[Tensor, Tensor]:
        """offset and scale as float32 (C,) tensors."""
        off = torch.tensor(self.offset, dtype=torch.float32, device=device)
        return off, torch.tensor(self.scale, dtype=torch.float32, device=device)

    def normalize_tensor(self, x: Tensor) -> Tensor:
        self._check(x.shape[-1])
        off, scale = self.tensors(x.device)
        return (x - off.to(x.dtype)) / scale.to(x.dtype)

    def denormalize_tensor(self, x: Tensor) -> Tensor:
        self._check(x.shape[-1])
        off, scale = self.tensors(x.device)
        return x * scale.to(x.dtype) + off.to(x.dtype)

    def concat(self, other: Normalizer) -> Normalizer:
        """The channels of self then of other (e.g. states then latents)."""
        if other.mode != self.mode:
            raise ShapeError(f"cannot join a {self.mode} and a {other.mode} normaliser")
        return Normalizer(self.mode, self.offset + other.offset, self.scale + other.scale)

    def to_dict(self) -> dict[str, Any]:
        return {"mode": self.mode, "offset": list(self.offset), "scale": list(self.scale)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Normalizer:
        try:
            return cls(
                str(data["mode"]),
                tuple(float(v) for v in data["offset"]),
                tuple(float(v) for v in data["scale"]),
            )
        except (KeyError, TypeError, ValueError, ShapeError) as exc:
            raise CheckpointError(f"bad normaliser record {dict(data)!r}: {exc}") from None
