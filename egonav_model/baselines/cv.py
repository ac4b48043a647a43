"""Constant velocity: the future continues the last past step's velocity, heading held.

No weights and no training: future position i (i = 1 .. F) is p_t + i (p_t - p_{t-1}) and the
orientation stays that of the current state.

It works on the normalised states directly, and that is exact, not an approximation: the
normaliser is per channel x_n = (x - o) / s, and the rule is an affine combination of past
values with weights that sum to one, (1 + i) x_t - i x_{t-1} (held channels: the weight 1 on
x_t). An affine map commutes with such a combination, the offset cancelling because the
weights sum to one and the scale factoring out, so predicting in normalised units and
de-normalising equals predicting in metres.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from ..config import ModelConfig
from ..errors import ConfigError
from ._common import DIRECT, check_inputs, check_request, check_target

__all__ = ["ConstantVelocity"]

POSITION = slice(0, 3)
"""State channels of the position (xyz); the rest (ortho6d) are held."""


class ConstantVelocity(nn.Module):
    """The constant-velocity baseline (the `cv` variant): deterministic, without weights."""

    samplers: tuple[str, ...] = (DIRECT,)
    trainable = False
    stochastic = False

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        if config.past_steps < 2:
            raise ConfigError(
                f"the constant-velocity model needs past_steps >= 2 (a velocity is the "
                f"difference of the last two states), got past_steps={config.past_steps}; "
                "use a longer past"
            )
        if config.target_channels != config.state_dim:
            raise ConfigError(
                f"the constant-velocity model predicts states only, but target_channels="
                f"{config.target_channels} (predict_latents = true); use the cv variant"
            )
        self.config = config

    def forward(self, past: Tensor) -> Tensor:
        """past (B, P, S) normalised -> the future (B, F, S) normalised."""
        last, before = past[:, -1:, :], past[:, -2:-1, :]  # (B, 1, S) each
        future = last.expand(-1, self.config.future_steps, -1).clone()  # held channels
        velocity = (last - before)[..., POSITION]  # (B, 1, 3), a step's displacement
        f = self.config.future_steps
        steps = torch.arange(1, f + 1, device=past.device, dtype=past.dtype)[:, None]  # (F, 1)
        future[..., POSITION] += steps * velocity
        return future

    def draw(
        self,
        batch: int,
        generator: torch.Generator | None,
        device: torch.device,
        progress: float = 1.0,
    ) -> tuple[Tensor, ...]:
        """No random numbers: an empty tuple."""
        return ()

    def loss(
        self,
        target: Tensor,
        past: Tensor,
        latent: Tensor | None = None,
        generator: torch.Generator | None = None,
        draws: tuple[Tensor, ...] | None = None,
    ) -> Tensor:
        """A zero () that requires no gradient: nothing to fit (`trainable` is False, so the
        trainer saves the model without a loop). The shapes are still checked."""
        check_inputs(self.config, past, latent)
        check_target(self.config, target, past)
        return torch.zeros((), device=target.device, dtype=target.dtype)

    @torch.inference_mode()
    def sample(
        self,
        past: Tensor,
        latent: Tensor | None = None,
        n_samples: int = 15,
        sampler: str = "",
        *,
        generator: torch.Generator | None = None,
        latent_std: Tensor | None = None,
        **options: Any,
    ) -> Tensor:
        """past (B, P, S) normalised -> (B, n_samples, F, S), the one future repeated.

        `latent`, `generator` and `latent_std` are accepted and unused (no panorama, no
        randomness)."""
        check_request("constant-velocity", self.samplers, sampler, n_samples, options)
        check_inputs(self.config, past, latent)
        future = self(past)
        return future[:, None].expand(-1, n_samples, -1, -1).contiguous()
