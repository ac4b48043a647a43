"""What the three baselines share: the checks of a `sample` request (the input checks,
`check_inputs` and `check_target`, are every model's: `egonav_model.models`)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from ..errors import ConfigError
from ..models import check_inputs, check_target

__all__ = ["DIRECT", "check_inputs", "check_progress", "check_request", "check_target"]

DIRECT = "direct"
"""The baselines' one sampler: a forward pass (no chain of steps)."""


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
            f"{', '.join(samplers)} sampler takes none (steps, ddpm_steps, "
            "guidance_scale and guidance_from_t are the diffusion model's)"
        )


def check_progress(progress: float) -> float:
    """`progress`, the share of training done, checked to lie in [0, 1]."""
    if not 0.0 <= progress <= 1.0:
        raise ConfigError(
            f"progress must be in [0, 1] (the share of training done), got {progress!r}"
        )
    return float(progress)
