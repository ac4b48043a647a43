"""One contract for every trajectory model: the diffusion model, its ablations and the baselines.

The trainer, the predictor and the evaluation see a model only through `TrajectoryModel`: all
tensors are normalised (the run's normalisers), past (B, P, 9), latent (B, L) or None, targets
and samples (B, F, C) with C = `config.target_channels`.

    model = build_model(cfg)                      # the family of cfg.variant
    draws = model.draw(batch, generator, device, progress)
    loss = model.loss(target, past, latent, draws=draws)
    x = model.sample(past, latent, n_samples=15, sampler=model.samplers[0])   # (B, 15, F, C)

A family is one module: `diffusion` (egonav_model.diffusion) and the baselines of
`egonav_model.baselines` (`cv`, `lstm`, `cxa`). The checkpoint's kind is the family's name.
"""

from __future__ import annotations

import importlib
from typing import Any, Protocol, runtime_checkable

import torch
from torch import Tensor, nn

from .config import BASELINES, ModelConfig
from .errors import ShapeError

__all__ = ["FAMILIES", "TrajectoryModel", "build_model", "model_class"]

FAMILIES: dict[str, tuple[str, str]] = {
    "diffusion": ("egonav_model.diffusion", "TrajectoryDiffusion"),
    "cv": ("egonav_model.baselines.cv", "ConstantVelocity"),
    "lstm": ("egonav_model.baselines.lstm", "LSTMVAE"),
    "cxa": ("egonav_model.baselines.cxa", "CXATransformer"),
}
"""Family name -> (module, class). One line adds a model."""
assert set(FAMILIES) == {"diffusion", *BASELINES}


@runtime_checkable
class TrajectoryModel(Protocol):
    """What every trajectory model offers (an `nn.Module` besides)."""

    config: ModelConfig
    samplers: tuple[str, ...]
    """The sampler names `sample` accepts, the default first (`ddpm`, `ddim`, `hybrid` for the
    diffusion model; `direct` for the baselines)."""
    trainable: bool
    """False for a model without weights to fit (constant velocity): the trainer saves it at
    step 0 and does not loop."""
    stochastic: bool
    """Whether its samples of one window differ (False: best of N equals best of 1)."""

    def draw(
        self,
        batch: int,
        generator: torch.Generator | None,
        device: torch.device,
        progress: float = 1.0,
    ) -> tuple[Tensor, ...]:
        """The random numbers of a training batch of `batch` windows, drawn from `generator`
        on `device` (the trainer draws the whole batch on the CPU and gives each rank its
        rows: every tensor's first axis is the batch). `progress` in [0, 1] is the share of
        training done (for schedules such as scheduled sampling)."""
        ...

    def loss(
        self,
        target: Tensor,
        past: Tensor,
        latent: Tensor | None = None,
        generator: torch.Generator | None = None,
        draws: tuple[Tensor, ...] | None = None,
    ) -> Tensor:
        """The training loss () of a batch; `draws` as `draw` makes them (drawn from
        `generator` when None)."""
        ...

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
        """(B, n_samples, F, C) normalised futures. `sampler` '' is the model's default;
        `latent_std` (B, L), the VAE posterior's standard deviation in normalised units,
        for models that sample the visual encoding; `options` are a sampler's own (steps,
        ddpm_steps, guidance_scale, guidance_from_t) and are refused by models without them."""
        ...


def model_class(family: str) -> type[nn.Module]:
    """The class of a family (imported on first use)."""
    if family not in FAMILIES:
        from .errors import ConfigError

        raise ConfigError(
            f"unknown model family {family!r}; the families are {', '.join(FAMILIES)}"
        )
    module, name = FAMILIES[family]
    cls: type[nn.Module] = getattr(importlib.import_module(module), name)
    return cls


def build_model(config: ModelConfig) -> Any:
    """A fresh model of `config.family`, built from `config` alone: an `nn.Module` that is a
    `TrajectoryModel` (typed Any: Python's types cannot say both)."""
    return model_class(config.family)(config)


def check_inputs(config: ModelConfig, past: Tensor, latent: Tensor | None) -> None:
    """past (B, P, S); latent (B, L), required when the model sees the panorama (else
    ignored); every model checks its inputs with it."""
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
