"""The scene-aware trajectory diffusion model (EgoNav, Sec. III-E): a 1-D UNet that denoises
the (future_steps, state_dim [+ latent_dim]) sequence of future states [and future panorama
latents], conditioned on the past states and the current latent, with classifier-free guidance.

Everything here is in normalised units (see `normalize.py`): the caller normalises the past and
the target before `loss` and de-normalises what `sample` returns.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterator, Sequence

import torch
from torch import Tensor, nn

from .config import ModelConfig
from .models import check_inputs, check_target
from .schedulers import Sampler, make_noise_scheduler, make_sampler
from .unet1d import ConditionalUnet1D

__all__ = ["EMA", "TrajectoryDiffusion", "autocast", "randn"]


def autocast(
    device: torch.device | str, enabled: bool = True
) -> contextlib.AbstractContextManager[None]:
    """bf16 autocast on CUDA when `enabled`; a no-op on the CPU (float32 there)."""
    dev = torch.device(device)
    if enabled and dev.type == "cuda":
        return torch.autocast("cuda", dtype=torch.bfloat16)
    return contextlib.nullcontext()


def randn(
    shape: tuple[int, ...], generator: torch.Generator | None, device: torch.device
) -> Tensor:
    """Standard normal noise on `device`, drawn from `generator` wherever that lives (a CPU
    generator gives the same numbers on any device)."""
    gen_device = generator.device if generator is not None else device
    return torch.randn(shape, generator=generator, device=gen_device).to(device)


class TrajectoryDiffusion(nn.Module):
    """eps-prediction diffusion over future trajectories (and latents), EgoNav's model and its
    ablations, all decided by the `ModelConfig`."""

    alphas_cumprod: Tensor
    samplers = ("hybrid", "ddpm", "ddim")
    trainable = True
    stochastic = True

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        d = config.diffusion
        scheduler = make_noise_scheduler(d)
        acp = scheduler.alphas_cumprod.clone().float()
        x0 = d.prediction_type == "sample"
        self.unet = ConditionalUnet1D(
            in_channels=config.target_channels,
            horizon=config.future_steps,
            past_steps=config.past_steps,
            state_dim=config.state_dim,
            latent_dim=config.latent_dim if config.use_panorama else 0,
            config=config.unet,
            use_attention=config.use_attention,
            input_skip=skip_scale(acp, d.skip_data_std) if x0 and d.scaled_skip else None,
            temporal_basis=config.temporal_basis,
        )
        self.register_buffer("alphas_cumprod", acp, persistent=False)
        self._samplers: dict[tuple[str, int | None, int | None], Sampler] = {}

    @property
    def device(self) -> torch.device:
        return self.unet.null_past.device

    def forward(
        self,
        sample: Tensor,
        timestep: Tensor | int,
        past: Tensor,
        latent: Tensor | None = None,
        keep_cond: Tensor | None = None,
    ) -> Tensor:
        """sample: (B, F, C) noisy target, timestep: (B,) or int, past: (B, P, S), latent:
        (B, L) or None, keep_cond: (B,) bool or None -> predicted noise (B, F, C)."""
        return self.unet(sample, timestep, past, latent, keep_cond)

    # --- training -----------------------------------------------------------------------------

    def add_noise(self, target: Tensor, noise: Tensor, timestep: Tensor) -> Tensor:
        """x_t = sqrt(abar_t) x_0 + sqrt(1 - abar_t) eps (DDPM eq. 4); target, noise (B, F, C),
        timestep (B,) long."""
        abar = self.alphas_cumprod[timestep].to(target.dtype)[:, None, None]
        return abar.sqrt() * target + (1 - abar).sqrt() * noise

    def draw(
        self,
        batch: int,
        generator: torch.Generator | None,
        device: torch.device,
        progress: float = 1.0,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """The random numbers of a training batch: timesteps (B,) uniform over the schedule,
        noise (B, F, C), and which samples keep their conditions (B,) bool (the rest are
        dropped, `cfg_drop_prob` of them, for classifier-free guidance). `progress` (the
        share of training done) is not used: the draws are the same at every step."""
        gen_device = generator.device if generator is not None else device
        t_max = self.config.diffusion.num_train_timesteps
        timestep = torch.randint(0, t_max, (batch,), generator=generator, device=gen_device)
        shape = (batch, self.config.future_steps, self.config.target_channels)
        noise = randn(shape, generator, device)
        drop = torch.rand(batch, generator=generator, device=gen_device).to(device)
        return timestep.to(device), noise, drop >= self.config.diffusion.cfg_drop_prob

    def loss(
        self,
        target: Tensor,
        past: Tensor,
        latent: Tensor | None = None,
        generator: torch.Generator | None = None,
        draws: tuple[Tensor, Tensor, Tensor] | None = None,
    ) -> Tensor:
        """Smooth L1 between the true and the predicted noise (or clean future, per
        `prediction_type`) at a uniformly drawn timestep, its channels weighed per
        `loss_balance`; both conditions dropped together for `cfg_drop_prob` of the samples.

        target: (B, F, C) normalised future [states | latents], past: (B, P, S), latent: (B, L);
        draws: the batch's (timestep, noise, keep) as `draw` makes them (drawn here from
        `generator` when None).
        """
        check_inputs(self.config, past, latent)
        check_target(self.config, target, past)
        timestep, noise, keep = draws or self.draw(target.shape[0], generator, target.device)
        with autocast(target.device, self.config.train.mixed_precision):
            pred = self.unet(self.add_noise(target, noise, timestep), timestep, past, latent, keep)
        goal = target if self.config.diffusion.prediction_type == "sample" else noise
        per_element = nn.functional.smooth_l1_loss(pred.float(), goal, reduction="none")
        states = self.config.state_dim
        if self.config.diffusion.loss_balance == "channels" or per_element.shape[-1] == states:
            return per_element.mean()
        w = self.config.diffusion.state_weight
        return w * per_element[..., :states].mean() + (1 - w) * per_element[..., states:].mean()

    # --- sampling -----------------------------------------------------------------------------

    def guided_noise(
        self,
        sample: Tensor,
        timestep: int,
        past: Tensor,
        latent: Tensor | None,
        guidance_scale: float,
        condition: Sequence[Tensor] | None = None,
    ) -> Tensor:
        """Classifier-free guided noise eps_u + w (eps_c - eps_u), (N, F, C).

        With w = 1 it is the conditional model alone, one pass; with w = 0 the unconditional
        model alone, one pass; otherwise both branches go through the UNet as one batch of 2N
        (the second half with the null condition). `condition`: the UNet's block conditions
        of this step for the rows it runs (N, or 2N with both branches), computed beforehand
        (`step_conditions`).
        """
        if guidance_scale == 1.0:
            return self.unet(sample, timestep, past, latent, condition=condition)
        n = sample.shape[0]
        if guidance_scale == 0.0:
            null = torch.zeros(n, dtype=torch.bool, device=sample.device)
            return self.unet(sample, timestep, past, latent, null, condition=condition)
        keep = torch.arange(2 * n, device=sample.device) < n
        both = self.unet(
            torch.cat([sample, sample]),
            timestep,
            torch.cat([past, past]),
            None if latent is None else torch.cat([latent, latent]),
            keep,
            condition=condition,
        )
        cond, uncond = both.chunk(2)
        return uncond + guidance_scale * (cond - uncond)

    def step_conditions(
        self,
        timesteps: Sequence[int],
        past: Tensor,
        latent: Tensor | None,
        n_samples: int,
        guidance_scale: float | Sequence[float],
    ) -> Iterator[list[Tensor]]:
        """The UNet's block conditions of each step of a sample call, in turn.

        The past and the latent do not change across the denoising steps and are the same for
        the n samples of a window: their embeddings are computed once, on the B windows (x 2
        with guidance: the conditional rows, then the null ones), and each step embeds only
        its timestep, on those rows, before the result is repeated for the samples. Each
        step's list holds (B n [x 2], C_block) tensors, in the batch order `guided_noise`
        builds (windows in turn, their samples together; the null half second).
        `guidance_scale`: one scale for every step, or one a step (a step at scale 1 gets the
        conditional rows alone, at scale 0 the null rows alone).
        """
        scales = (
            [float(guidance_scale)] * len(timesteps)
            if isinstance(guidance_scale, int | float)
            else [float(g) for g in guidance_scale]
        )
        rows = past.shape[0]
        with_cond = any(g != 0.0 for g in scales)  # some step runs the conditional rows
        with_null = any(g != 1.0 for g in scales)  # some step runs the null rows
        keep = torch.tensor([True] * (rows * with_cond) + [False] * (rows * with_null))
        if with_cond and with_null:
            past = torch.cat([past, past])
            latent = None if latent is None else torch.cat([latent, latent])
        unet = self.unet
        context = unet.embed_context(past, latent, keep.to(past.device))
        for t, g in zip(timesteps, scales, strict=True):
            timestep = torch.full((1,), t, device=past.device, dtype=torch.long)
            cond = unet.condition_from_context(timestep, context)
            blocks = unet.block_conditions(cond)
            if with_cond and with_null and g in (0.0, 1.0):  # one branch: its rows alone
                blocks = [c[:rows] if g == 1.0 else c[rows:] for c in blocks]
            yield [c.repeat_interleave(n_samples, dim=0) for c in blocks]

    def sampler(
        self, name: str, steps: int | None = None, ddpm_steps: int | None = None
    ) -> Sampler:
        """The named sampler on this model's schedule (cached)."""
        key = (name, steps, ddpm_steps)
        if key not in self._samplers:
            kwargs = {"steps": steps} | ({"ddpm_steps": ddpm_steps} if name == "hybrid" else {})
            self._samplers[key] = make_sampler(name, self.config.diffusion, **kwargs)
        return self._samplers[key]

    @torch.inference_mode()
    def sample(
        self,
        past: Tensor,
        latent: Tensor | None = None,
        n_samples: int = 15,
        sampler: str = "",
        *,
        steps: int | None = None,
        ddpm_steps: int | None = None,
        guidance_scale: float | None = None,
        guidance_from_t: int | None = None,
        generator: torch.Generator | None = None,
        latent_std: Tensor | None = None,
    ) -> Tensor:
        """Draw `n_samples` futures for each of B conditions, all in one batch a step.

        past: (B, P, S) normalised, latent: (B, L) normalised or None (ignored by models
        without the panorama) -> (B, n_samples, F, C) normalised.
        `sampler`: `ddpm`, `ddim` or `hybrid` ('' is `hybrid`); `steps` its (DDIM) steps,
        `ddpm_steps` the hybrid's k; `guidance_scale` and `guidance_from_t` (guidance at the
        steps t >= it, the conditional model alone below) default from the config.
        `latent_std` is not used: the diffusion model conditions on the latent's mean.
        """
        check_inputs(self.config, past, latent)
        sampler = sampler or self.samplers[0]
        d = self.config.diffusion
        scale = d.guidance_scale if guidance_scale is None else guidance_scale
        from_t = d.guidance_from_t if guidance_from_t is None else guidance_from_t
        chosen = self.sampler(sampler, steps, ddpm_steps)
        b, n, device = past.shape[0], n_samples, self.device
        past, latent = past.to(device), None if latent is None else latent.to(device)
        if not self.config.use_panorama:
            latent = None
        past_n = past.repeat_interleave(n, dim=0)
        latent_n = None if latent is None else latent.repeat_interleave(n, dim=0)
        shape = (b * n, self.config.future_steps, self.config.target_channels)
        x = randn(shape, generator, device)
        timesteps = chosen.timesteps
        scales = guidance_per_step(timesteps, scale, from_t)
        conditions = self.step_conditions(timesteps, past, latent, n, scales)
        for t, g in zip(timesteps, scales, strict=True):
            with autocast(device, self.config.train.mixed_precision):
                eps = self.guided_noise(x, t, past_n, latent_n, g, next(conditions))
            x = chosen.step(eps.float(), t, x, generator)
        return x.view(b, n, *shape[1:])

    def split_target(self, x: Tensor) -> tuple[Tensor, Tensor | None]:
        """(..., F, C) -> states (..., F, S) and latents (..., F, L) (None without them)."""
        s = self.config.state_dim
        return x[..., :s], (x[..., s:] if self.config.predict_latents else None)


def guidance_per_step(timesteps: Sequence[int], scale: float, from_t: int) -> list[float]:
    """The guidance scale of each sampling step: `scale` at the steps t >= from_t, 1 (the
    conditional model alone) below."""
    return [scale if t >= from_t else 1.0 for t in timesteps]


def skip_scale(alphas_cumprod: Tensor, data_std: float) -> Tensor:
    """c_skip(t) = sqrt(abar) s^2 / (abar s^2 + 1 - abar): the least-squares estimate of x_0
    from x_t alone for data of standard deviation s (EDM's c_skip in the variance-preserving
    form), ~1 at t = 0 and ~0 at the noisy end; (T,)."""
    abar = alphas_cumprod.double()
    s2 = data_std**2
    return (abar.sqrt() * s2 / (abar * s2 + 1 - abar)).float()


class EMA:
    """An exponential moving average of a model's weights, the copy used for sampling.

    The effective decay warms up as min(decay, (1 + n) / (10 + n)) after n updates, so a short
    run's EMA is not dominated by its random initialisation. Buffers are copied.
    """

    def __init__(self, model: nn.Module, decay: float) -> None:
        self.module = copy.deepcopy(model).eval().requires_grad_(False)
        self.decay = decay
        self.updates = 0

    def current_decay(self) -> float:
        return min(self.decay, (1 + self.updates) / (10 + self.updates))

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        self.updates += 1
        weight = 1.0 - self.current_decay()
        ema_p: list[Tensor] = list(self.module.parameters())
        new_p: list[Tensor] = [p.detach() for p in model.parameters()]
        torch._foreach_lerp_(ema_p, new_p, weight)
        for eb, b in zip(self.module.buffers(), model.buffers(), strict=True):
            eb.copy_(b)

    def parameters(self) -> Iterator[nn.Parameter]:
        return self.module.parameters()

    def state_dict(self) -> dict[str, Tensor]:
        return self.module.state_dict()

    def load_state_dict(self, state: dict[str, Tensor], updates: int) -> None:
        self.module.load_state_dict(state)
        self.updates = updates
