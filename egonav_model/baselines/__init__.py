"""The paper's baselines, each a `TrajectoryModel` family of its own module (see
`egonav_model.models.FAMILIES`): constant velocity (`cv`, no weights), the LSTM-VAE (`lstm`)
and the cascaded cross-attention transformer of Qiu et al. 2022 (`cxa`)."""

from __future__ import annotations

from .cv import ConstantVelocity
from .cxa import CXATransformer
from .lstm import LSTMVAE

__all__ = ["LSTMVAE", "CXATransformer", "ConstantVelocity"]
