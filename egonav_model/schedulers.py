"""Samplers: DDPM, DDIM and EgoNav's hybrid, behind one small contract.

A sampler holds no model (as diffusers' schedulers). It lists the timesteps at which the model
is evaluated, in order, and turns the model's noise prediction at one of them into the next,
less noisy sample; the denoising loop lives with the model (`TrajectoryDiffusion.sample`)::

    x = torch.randn(shape)
    for t in sampler.timesteps:
        x = sampler.step(model(x, t), t, x, generator)

Timesteps are diffusers' indices 0 .. T-1: the model at t sees x_t with noise level
alpha_bar[t], and the final step (to x_0, clean) is taken from t = 0 (DDPM) or from the last
DDIM timestep with alpha_bar = 1 after it. The paper numbers them 1 .. T.

- `ddpm`: T steps t = T-1 .. 0 with diffusers' `DDPMScheduler(variance_type="fixed_small")`:
  the noise's variance is beta_tilde_t = (1 - abar_{t-1}) / (1 - abar_t) beta_t (DDPM eq. 7).
- `ddim`: n deterministic steps (eta = 0) on timesteps sub-sampled uniformly from T-1 down:
  diffusers' "trailing" spacing (999, 949, ..., 49 for n = 20), so the first step starts from
  pure noise and the last lands on x_0.
- `hybrid`: n DDIM steps on a uniform grid from T-1 down to k-1 (the paper's step k), then the
  k DDPM steps k-1 .. 0 of the full schedule (paper: 20 + 5 and 20 + 10). With k = 0 it is the
  `ddim` sampler exactly.

The DDIM update is written out (`ddim_step`, DDIM eq. 12) because diffusers' `DDIMScheduler`
derives the previous timestep as t - T // n, which is not the grid's next point when n does
not divide the interval (the hybrid's 995 steps over 20 jumps); it is checked step by step
against `DDIMScheduler.step` where both apply (tests/test_model_schedulers.py).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np
import torch
from diffusers.schedulers.scheduling_ddim import DDIMScheduler
from diffusers.schedulers.scheduling_ddpm import DDPMScheduler
from torch import Tensor

from .config import DiffusionConfig
from .errors import ConfigError

__all__ = [
    "SAMPLERS",
    "DDIMSampler",
    "DDPMSampler",
    "HybridSampler",
    "Sampler",
    "ddim_step",
    "diffusers_ddim",
    "make_noise_scheduler",
    "make_sampler",
    "uniform_grid",
]


class Sampler(Protocol):
    """The sampler contract: the model's timesteps in order, and one reverse step."""

    name: str

    @property
    def timesteps(self) -> list[int]:
        """Timesteps at which the model is evaluated, first (noisiest) to last."""
        ...

    def step(
        self, model_output: Tensor, timestep: int, sample: Tensor, generator: torch.Generator | None
    ) -> Tensor:
        """x_t and the predicted noise at t -> the sample at the next timestep (or x_0)."""
        ...


def make_noise_scheduler(config: DiffusionConfig) -> DDPMScheduler:
    """The training-time schedule (`add_noise`) and the DDPM sampler: diffusers' DDPMScheduler
    with the fixed small variance."""
    return DDPMScheduler(
        num_train_timesteps=config.num_train_timesteps,
        beta_schedule=config.beta_schedule,
        beta_start=config.beta_start,
        beta_end=config.beta_end,
        variance_type="fixed_small",
        clip_sample=config.clip_sample,
        clip_sample_range=config.clip_sample_range,
        prediction_type=config.prediction_type,
    )


def diffusers_ddim(config: DiffusionConfig) -> DDIMScheduler:
    """diffusers' DDIMScheduler on the same schedule, trailing spacing, alpha_bar = 1 after the
    last step (used for its schedule, and as the reference the tests check `ddim_step` on)."""
    return DDIMScheduler(
        num_train_timesteps=config.num_train_timesteps,
        beta_schedule=config.beta_schedule,
        beta_start=config.beta_start,
        beta_end=config.beta_end,
        clip_sample=config.clip_sample,
        clip_sample_range=config.clip_sample_range,
        set_alpha_to_one=True,
        prediction_type=config.prediction_type,
        timestep_spacing="trailing",
    )


def uniform_grid(num_train_timesteps: int, steps: int, end: int) -> list[int]:
    """`steps` + 1 points spaced uniformly from T-1 down to `end` (-1 is x_0), rounded: the
    model is evaluated at the first `steps`, the last is where the final jump lands."""
    top = num_train_timesteps - 1
    if not 0 < steps <= top - end:
        raise ConfigError(
            f"{steps} DDIM steps do not fit between timestep {top} and {end}; "
            f"use between 1 and {top - end} steps"
        )
    grid = np.round(np.linspace(top, end, steps + 1)).astype(np.int64)
    return [int(t) for t in grid]


def ddim_step(
    alphas_cumprod: Tensor,
    model_output: Tensor,
    timestep: int,
    prev_timestep: int,
    sample: Tensor,
    clip_range: float | None = None,
    prediction_type: str = "epsilon",
) -> Tensor:
    """One deterministic DDIM step (eta = 0) from x_t to x_{t_prev} (-1: x_0), for a model that
    predicts the noise (`epsilon`) or the clean sample (`sample`: eps = (x_t - sqrt(abar_t) x0) /
    sqrt(1 - abar_t)).

    DDIM eq. 12: x_prev = sqrt(abar_prev) x0_hat + sqrt(1 - abar_prev) eps,
    with x0_hat = (x_t - sqrt(1 - abar_t) eps) / sqrt(abar_t), clamped to +-clip_range if
    given (eps then left as predicted, as diffusers' default).
    """
    abar_t = alphas_cumprod[timestep].to(sample.dtype)
    abar_prev = (
        alphas_cumprod[prev_timestep].to(sample.dtype)
        if prev_timestep >= 0
        else torch.ones((), dtype=sample.dtype)
    )
    if prediction_type == "sample":  # the model predicts x0; its noise follows from x_t
        x0 = model_output
        if clip_range is not None:
            x0 = x0.clamp(-clip_range, clip_range)
        eps = (sample - abar_t.sqrt() * x0) / (1 - abar_t).sqrt()
        return abar_prev.sqrt() * x0 + (1 - abar_prev).sqrt() * eps
    x0 = (sample - (1 - abar_t).sqrt() * model_output) / abar_t.sqrt()
    if clip_range is not None:
        x0 = x0.clamp(-clip_range, clip_range)
    return abar_prev.sqrt() * x0 + (1 - abar_prev).sqrt() * model_output


class DDPMSampler:
    """Ancestral DDPM, fixed small variance: all T steps T-1 .. 0 by default, `steps` evenly
    strided ones (diffusers' respacing), or the given `timesteps` (descending)."""

    name = "ddpm"

    def __init__(
        self,
        config: DiffusionConfig,
        steps: int | None = None,
        timesteps: Sequence[int] | None = None,
    ) -> None:
        self.scheduler = make_noise_scheduler(config)
        if timesteps is not None:
            self.scheduler.set_timesteps(timesteps=list(timesteps))
        else:
            n = config.num_train_timesteps if steps is None else steps
            if not 0 < n <= config.num_train_timesteps:
                raise ConfigError(f"DDPM steps must be in 1..{config.num_train_timesteps}, got {n}")
            self.scheduler.set_timesteps(n)
        self._timesteps = [int(t) for t in self.scheduler.timesteps]

    @property
    def timesteps(self) -> list[int]:
        return list(self._timesteps)

    def step(
        self, model_output: Tensor, timestep: int, sample: Tensor, generator: torch.Generator | None
    ) -> Tensor:
        out = self.scheduler.step(
            model_output, timestep, sample, generator=generator, return_dict=False
        )
        prev: Tensor = out[0]
        return prev


class DDIMSampler:
    """Deterministic DDIM (eta = 0) over a uniform grid from T-1 down to `end` (-1: to x_0)."""

    name = "ddim"

    def __init__(self, config: DiffusionConfig, steps: int | None = None, end: int = -1) -> None:
        steps = config.ddim_steps if steps is None else steps
        ref = diffusers_ddim(config)
        self.alphas_cumprod = ref.alphas_cumprod.clone()
        self.clip_range = config.clip_sample_range if config.clip_sample else None
        self.prediction_type = config.prediction_type
        self.grid = uniform_grid(config.num_train_timesteps, steps, end)
        self._next = dict(zip(self.grid[:-1], self.grid[1:], strict=True))

    @property
    def timesteps(self) -> list[int]:
        return self.grid[:-1]

    def step(
        self,
        model_output: Tensor,
        timestep: int,
        sample: Tensor,
        generator: torch.Generator | None = None,
    ) -> Tensor:
        prev = self._next[int(timestep)]
        acp = self.alphas_cumprod.to(sample.device)
        return ddim_step(
            acp, model_output, int(timestep), prev, sample, self.clip_range, self.prediction_type
        )


class HybridSampler:
    """EgoNav's hybrid: `ddim_steps` DDIM steps from T-1 down to step k (diffusers index k-1),
    then the DDPM steps k-1 .. 0 of the full schedule, k = `ddpm_steps`."""

    name = "hybrid"

    def __init__(
        self,
        config: DiffusionConfig,
        ddim_steps: int | None = None,
        ddpm_steps: int | None = None,
    ) -> None:
        n = config.hybrid_ddim_steps if ddim_steps is None else ddim_steps
        k = config.hybrid_ddpm_steps if ddpm_steps is None else ddpm_steps
        top = config.num_train_timesteps - 1
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 0 <= k <= top:
            raise ConfigError(
                f"ddpm_steps must be a whole number 0..{top} (the DDPM steps at the end of "
                f"{config.num_train_timesteps}, the DDIM steps before them), got {k!r}"
            )
        self.k = k
        self.ddim = DDIMSampler(config, n, end=k - 1)
        self.ddpm = DDPMSampler(config, timesteps=range(k - 1, -1, -1)) if k else None

    @property
    def timesteps(self) -> list[int]:
        return self.ddim.timesteps + (self.ddpm.timesteps if self.ddpm else [])

    def step(
        self, model_output: Tensor, timestep: int, sample: Tensor, generator: torch.Generator | None
    ) -> Tensor:
        if timestep >= self.k or self.ddpm is None:
            return self.ddim.step(model_output, timestep, sample)
        return self.ddpm.step(model_output, timestep, sample, generator)


SAMPLERS: dict[str, Callable[..., Sampler]] = {
    "ddpm": lambda config, steps=None: DDPMSampler(config, steps),
    "ddim": lambda config, steps=None: DDIMSampler(config, steps),
    "hybrid": lambda config, steps=None, ddpm_steps=None: HybridSampler(config, steps, ddpm_steps),
}
"""Sampler name -> factory(config, steps=None, ...). `steps`: DDPM's strided steps (default all),
DDIM's steps, the hybrid's DDIM steps (its `ddpm_steps` the k of the paper)."""


def make_sampler(name: str, config: DiffusionConfig, **kwargs: int | None) -> Sampler:
    """The sampler called `name` (`ddpm`, `ddim`, `hybrid`) on `config`'s schedule."""
    try:
        factory = SAMPLERS[name]
    except KeyError:
        raise ConfigError(
            f"unknown sampler {name!r}; the samplers are {', '.join(SAMPLERS)}"
        ) from None
    try:
        return factory(config, **kwargs)
    except TypeError as exc:
        raise ConfigError(f"bad options {kwargs} for sampler {name!r}: {exc}") from None
