"""The future states as a model denoises them, and back (`diffusion.state_target`).

`states`: the future in E(t), normalised with the state normaliser (the past's too).
`cv_offset`: each future position less its constant-velocity continuation of the past (the
current position plus i steps of the mean velocity over the last `cv_velocity_steps`), the
orientation channels as they are, normalised with a normaliser of its own (`future`, fitted on
the training split's offsets). Both directions work in metres on NumPy arrays of any leading
shape, so the trainer and the predictor share them:

    target = encode_future(future, past, norms, cfg)        # (..., F, 9) normalised
    future = decode_future(target, past, norms, cfg)        # (..., F, 9) in E(t)
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .config import ModelConfig
from .errors import CheckpointError, ShapeError
from .normalize import Normalizer

__all__ = ["constant_velocity", "decode_future", "encode_future", "future_normalizer", "offsets"]

POSITION = slice(0, 3)


def constant_velocity(
    past: NDArray[np.floating[Any]], future_steps: int, velocity_steps: int
) -> NDArray[np.float64]:
    """past (..., P, S) -> (..., F, 3): position p_t + i v for i = 1 .. F, v the mean step of
    the last `velocity_steps` past steps, (p_t - p_{t-k}) / k."""
    p = np.asarray(past, np.float64)
    if p.ndim < 2 or p.shape[-2] <= velocity_steps:
        raise ShapeError(
            f"constant velocity over {velocity_steps} steps needs more past steps than that, "
            f"got a past of shape {p.shape}"
        )
    last = p[..., -1, POSITION]
    v = (last - p[..., -1 - velocity_steps, POSITION]) / velocity_steps
    i = np.arange(1, future_steps + 1, dtype=np.float64)[:, None]
    return last[..., None, :] + i * v[..., None, :]


def offsets(
    future: NDArray[np.floating[Any]], past: NDArray[np.floating[Any]], cfg: ModelConfig
) -> NDArray[np.float64]:
    """The future (..., F, S) in metres with its positions less constant velocity."""
    out = np.array(future, np.float64)
    out[..., POSITION] -= constant_velocity(past, out.shape[-2], cfg.cv_velocity_steps)
    return out


def future_normalizer(
    future: NDArray[np.floating[Any]],
    past: NDArray[np.floating[Any]],
    cfg: ModelConfig,
    mode: str,
) -> Normalizer | None:
    """The `future` normaliser of a `cv_offset` model (None for `states`), fitted on the
    training windows' futures (N, F, S) and pasts (N, P, S)."""
    if not cfg.denoises_offsets:
        return None
    off = offsets(future, past, cfg)
    if cfg.diffusion.offset_norm == "step":  # a channel of every (step, channel)
        off = off.reshape(*off.shape[:-2], -1)
    return Normalizer.fit(off, mode)


def _by_step(
    norm: Normalizer, x: NDArray[np.floating[Any]], cfg: ModelConfig, inverse: bool
) -> NDArray[np.float64]:
    """(..., F, S) through the `future` normaliser: of F x S channels (`offset_norm = step`)
    or of S (`channel`)."""
    arr = np.asarray(x, np.float64)
    if cfg.diffusion.offset_norm == "channel":
        return norm.denormalize(arr) if inverse else norm.normalize(arr)
    flat = arr.reshape(*arr.shape[:-2], -1)
    out = norm.denormalize(flat) if inverse else norm.normalize(flat)
    return out.reshape(arr.shape)


def _future_norm(norms: dict[str, Normalizer], cfg: ModelConfig) -> Normalizer | None:
    if not cfg.denoises_offsets:
        return None
    if "future" not in norms:
        raise CheckpointError(
            "this model denoises offsets from constant velocity (diffusion.state_target = "
            "cv_offset) but its normalisers hold no 'future' entry; the run or checkpoint is "
            "incomplete: train it again"
        )
    return norms["future"]


def encode_future(
    future: NDArray[np.floating[Any]],
    past: NDArray[np.floating[Any]],
    norms: dict[str, Normalizer],
    cfg: ModelConfig,
) -> NDArray[np.float64]:
    """Future states (..., F, S) in E(t) -> the normalised target the model denoises."""
    norm = _future_norm(norms, cfg)
    if norm is None:
        return norms["state"].normalize(np.asarray(future))
    return _by_step(norm, offsets(future, past, cfg), cfg, inverse=False)


def decode_future(
    target: NDArray[np.floating[Any]],
    past: NDArray[np.floating[Any]],
    norms: dict[str, Normalizer],
    cfg: ModelConfig,
) -> NDArray[np.float64]:
    """The inverse of `encode_future`: normalised (..., F, S) -> states in E(t). `past`
    (..., P, S) in metres, its leading axes those of `target` or broadcast to them (a
    window's past for its samples: past (B, 1, P, S) with target (B, n, F, S))."""
    norm = _future_norm(norms, cfg)
    if norm is None:
        return norms["state"].denormalize(np.asarray(target))
    out = _by_step(norm, target, cfg, inverse=True)
    out[..., POSITION] += constant_velocity(past, out.shape[-2], cfg.cv_velocity_steps)
    return out
