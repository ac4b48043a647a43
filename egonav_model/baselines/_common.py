"""What the three baselines share: the checks of their inputs and of a `sample` request."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from torch import Tensor

from ..config import ModelConfig
from ..errors import ConfigError, ShapeError

DIRECT = "direct"
"""The baselines' one sampler: a forward pass (no chain of steps)."""


def check_inputs(config: ModelConfig, past: Tensor, latent: Tensor | None) -> None:
    """past (B, P, S); latent (B, L), required when the model sees the panorama (else
    ignored), as `TrajectoryDiffusion._check`."""
    c = config
    if past.ndim != 3 or past.shape[1:] != (c.past_steps, c.state_dim):
        raise ShapeError(
            f"past has shape {tuple(past.shape)}, the model expects (B, {c.past_steps}, "
            f"{c.state_dim})"
        )
    if not c.use_panorama:
        return
    if latent is None:
        raise ShapeError(
            f"this model ({c.variant}) is conditioned on the panorama; pass latent "
            f"(B, {c.latent_dim})"
        )
    if latent.shape != (past.shape[0], c.latent_dim):
        raise ShapeError(
            f"latent has shape {tuple(latent.shape)}, the model expects "
            f"({past.shape[0]}, {c.latent_dim})"
        )


def check_target(config: ModelConfig, target: Tensor, past: Tensor) -> None:
    """target (B, F, C) with the batch of `past`."""
    want = (past.shape[0], config.future_steps, config.target_channels)
    if tuple(target.shape) != want:
        raise ShapeError(
            f"target has shape {tuple(target.shape)}, the model expects (B, "
            f"{config.future_steps}, {config.target_channels}) with the past's B={past.shape[0]}"
        )


def check_request(
    model: str,
    samplers: tuple[str, ...],
    sampler: str,
    n_samples: int,
    options: Mapping[str, Any],
) -> None:
    """Refuse an unknown sampler, a non-positive `n_samples`, or any sampler option: the
    baselines' `direct` sampler has none. An option passed as None (a caller forwarding its
    unset `steps=None`) means "not given" and is accepted."""
    if sampler not in ("", *samplers):
        raise ConfigError(
            f"unknown sampler {sampler!r} for the {model} model; its samplers are "
            f"{', '.join(samplers)} (or '' for the default)"
        )
    if isinstance(n_samples, bool) or not isinstance(n_samples, int) or n_samples < 1:
        raise ConfigError(f"n_samples must be a positive integer, got {n_samples!r}")
    given = sorted(k for k, v in options.items() if v is not None)
    if given:
        raise ConfigError(
            f"unknown sampler option(s) {', '.join(given)} for the {model} model: its "
            f"{', '.join(samplers)} sampler takes none (steps, ddpm_steps and guidance_scale "
            "are the diffusion model's)"
        )


def check_progress(progress: float) -> float:
    """`progress`, the share of training done, checked to lie in [0, 1]."""
    if not 0.0 <= progress <= 1.0:
        raise ConfigError(
            f"progress must be in [0, 1] (the share of training done), got {progress!r}"
        )
    return float(progress)
