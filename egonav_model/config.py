"""Model configuration: frozen dataclasses, validated on construction, loadable from TOML.

A `ModelConfig` fixes everything that decides a trained model: horizons and rate, which inputs
it sees (the ablations), the VAE, the 1-D UNet, the noise schedule and the training settings.
It is saved inside every checkpoint (`to_dict`) and compared on resume (`diff`).

Three named sizes (`named_config`): `tiny` (tests, seconds on a CPU), `cpu` (the benchmark's
size: trains here in minutes and samples 15 trajectories in well under a second on 2 threads)
and `paper` (the paper's size, for GPUs). The paper's ablations are model variants
(`model_config(name, base)`), each a config the evaluation can name. A TOML file overrides any
field of a named base::

    base = "cpu"              # optional; the caller's default otherwise
    variant = "no_attention"  # optional; one of VARIANTS
    future_steps = 100
    [unet]
    widths = [64, 128, 256]
    [train]
    lr = 3e-4
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from .errors import ConfigError

__all__ = [
    "BASELINES",
    "CONFIG_NAMES",
    "DIFFUSION_VARIANTS",
    "NUM_CLASSES",
    "PANORAMA_SHAPE",
    "VARIANTS",
    "CXAConfig",
    "DiffusionConfig",
    "LSTMConfig",
    "ModelConfig",
    "TrainConfig",
    "UNetConfig",
    "VAEConfig",
    "load_config",
    "model_config",
    "named_config",
]

PANORAMA_SHAPE = (5, 180, 360)
"""The visual memory of SPEC §3.4: channels R, G, B, D, S; 180 rows x 360 columns."""
NUM_CLASSES = 8
"""Semantic classes of SPEC §3.3 (floor ... other)."""

BETA_SCHEDULES = ("linear", "scaled_linear", "squaredcos_cap_v2")
PREDICTION_TYPES = ("epsilon", "sample")
LOSS_BALANCES = ("channels", "groups")
STATE_TARGETS = ("states", "cv_offset")
OFFSET_NORMS = ("channel", "step")
MMD_KERNELS = ("imq", "rbf")
CONDITIONING = ("add", "film")
ACTIVATIONS = ("mish", "silu")

_T = TypeVar("_T")


def _fail(name: str, value: object, need: str, fix: str = "") -> typing.NoReturn:
    tail = f"; {fix}" if fix else ""
    raise ConfigError(f"{name} must be {need}, got {value!r}{tail}")


def _coerce(name: str, value: object, hint: object) -> object:
    """`value` as the annotated type `hint` (ints stay ints, lists become tuples), or a clear
    ConfigError naming the field."""
    if hint is bool:
        if not isinstance(value, bool):
            _fail(name, value, "true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            _fail(name, value, "an integer")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            _fail(name, value, "a number")
        if not math.isfinite(float(value)):
            _fail(name, value, "a finite number")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            _fail(name, value, "a string")
        return value
    if typing.get_origin(hint) is tuple:
        (item, _) = typing.get_args(hint)
        if not isinstance(value, list | tuple):
            _fail(name, value, "a list of integers")
        return tuple(_coerce(f"{name}[{i}]", v, item) for i, v in enumerate(value))
    raise AssertionError(f"no coercion for {hint!r}")  # pragma: no cover - a programming error


def _check_fields(obj: object, prefix: str = "") -> None:
    """Coerce every scalar field of a frozen dataclass to its annotated type, in place."""
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            continue
        value = _coerce(prefix + f.name, getattr(obj, f.name), hint)
        object.__setattr__(obj, f.name, value)


def _positive(obj: object, prefix: str, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not value > 0:
            _fail(prefix + name, value, "positive")


def _unit_interval(obj: object, prefix: str, *names: str, closed: bool = False) -> None:
    for name in names:
        value = getattr(obj, name)
        ok = 0.0 <= value <= 1.0 if closed else 0.0 <= value < 1.0
        if not ok:
            _fail(prefix + name, value, "in [0, 1]" if closed else "in [0, 1)")


def _one_of(obj: object, prefix: str, name: str, choices: tuple[str, ...]) -> None:
    value = getattr(obj, name)
    if value not in choices:
        _fail(prefix + name, value, f"one of {', '.join(choices)}")


@dataclass(frozen=True)
class VAEConfig:
    """The panorama VAE: (5, 180, 360) uint8 -> latent_dim numbers and back."""

    widths: tuple[int, ...] = (32, 64, 128, 128)
    """Channels after each down-sampling stage of the encoder (mirrored by the decoder)."""
    strides: tuple[int, ...] = (2, 2, 3, 3)
    """Down-sampling factor of each stage; their product must divide 180 and 360."""
    kernel_size: int = 3
    patchify: bool = False
    """The first stage is a patch embedding: a strides[0] x strides[0] convolution with the same
    stride (non-overlapping patches: no padding, the azimuth's seam falls between patches), and
    the decoder ends in its mirror, a 1 x 1 convolution to strides[0]^2 x the channels and a
    pixel shuffle; no convolution then runs at the panorama's full resolution (the costliest
    part of a training step otherwise). False: a kernel_size convolution of stride strides[0]
    first, and nearest up-sampling then a kernel_size convolution at full resolution last."""
    groups: int = 8
    """GroupNorm groups; every width must be a multiple."""
    activation: str = "mish"
    """The activation after each GroupNorm: `mish` or `silu` (x sigmoid(x): a close relative,
    about 5x cheaper forward and backward on a CPU)."""
    mmd_kernel: str = "imq"
    """InfoVAE's MMD kernel between batch latents and prior samples: `imq` or `rbf`."""
    mmd_weight: float = 10.0
    kl_weight: float = 1e-3
    """A down-weighted KL (per latent dimension) beside the MMD keeps the encoder's variance
    finite; 0 gives the pure MMD-VAE."""
    l1_weight: float = 1.0
    """L1 on R, G, B, D scaled to [0, 1]."""
    ce_weight: float = 1.0
    """Cross-entropy on the 8 classes."""
    lr: float = 1e-3
    batch_size: int = 32
    max_steps: int = 20_000

    def __post_init__(self) -> None:
        p = "vae."
        _check_fields(self, p)
        if not self.widths:
            _fail(p + "widths", self.widths, "a non-empty list")
        if len(self.strides) != len(self.widths):
            _fail(
                p + "strides",
                self.strides,
                f"as long as vae.widths ({len(self.widths)} entries)",
                "give one stride a stage",
            )
        factor = math.prod(self.strides)
        _, h, w = PANORAMA_SHAPE
        if any(s < 1 for s in self.strides) or h % factor or w % factor:
            _fail(
                p + "strides",
                self.strides,
                f"positive with a product dividing {h} and {w} (product {factor})",
                "use e.g. [2, 2, 3, 3] (product 36)",
            )
        for i, width in enumerate(self.widths):
            if width <= 0 or width % self.groups:
                _fail(
                    f"{p}widths[{i}]",
                    width,
                    f"a positive multiple of vae.groups={self.groups}",
                    "change the width or vae.groups",
                )
        if self.kernel_size < 1 or self.kernel_size % 2 == 0:
            _fail(p + "kernel_size", self.kernel_size, "an odd positive integer")
        if self.patchify and self.strides[0] < 2:
            _fail(
                p + "strides[0]",
                self.strides[0],
                "at least 2 with vae.patchify (it is the patch side)",
                "use e.g. strides = [4, 3, 3] or patchify = false",
            )
        _one_of(self, p, "activation", ACTIVATIONS)
        _one_of(self, p, "mmd_kernel", MMD_KERNELS)
        for name in ("mmd_weight", "kl_weight", "l1_weight", "ce_weight"):
            if getattr(self, name) < 0:
                _fail(p + name, getattr(self, name), "zero or positive")
        _positive(self, p, "lr", "batch_size", "max_steps", "groups")
        if self.batch_size < 2:
            _fail(p + "batch_size", self.batch_size, "at least 2 (the MMD compares a batch)")


@dataclass(frozen=True)
class UNetConfig:
    """The 1-D conditional UNet over the future steps (Diffusion Policy's layout plus a stack
    of transformer encoder blocks between the down and up paths, as EgoNav)."""

    widths: tuple[int, ...] = (64, 128, 256)
    """Channels of each level; levels = len(widths); the horizon is halved levels-1 times."""
    kernel_size: int = 5
    groups: int = 8
    """GroupNorm groups; every width must be a multiple."""
    blocks_per_level: int = 2
    """Residual blocks a level on the down path (the up path has the same)."""
    attention_layers: int = 2
    """Transformer encoder blocks between the down and up paths (0 only via use_attention)."""
    attention_heads: int = 4
    attention_ff_mult: int = 2
    """Feed-forward width of the attention blocks, as a multiple of the bottleneck width."""
    cond_dim: int = 128
    """Size of each condition's embedding (past states, current latent, timestep)."""
    conditioning: str = "add"
    """How the condition enters each block: `add` (a linear layer added to the block's output
    activation, as the paper) or `film` (scale and shift, as Diffusion Policy)."""
    activation: str = "mish"
    """The activation of the convolution blocks and the condition MLPs: `mish` (Diffusion
    Policy's) or `silu` (x sigmoid(x): a close relative, cheaper on a CPU). The attention
    blocks' feed-forward keeps GELU."""

    def __post_init__(self) -> None:
        p = "unet."
        _check_fields(self, p)
        if not self.widths:
            _fail(p + "widths", self.widths, "a non-empty list")
        _positive(self, p, "groups", "blocks_per_level", "attention_heads", "attention_ff_mult")
        _positive(self, p, "cond_dim")
        for i, width in enumerate(self.widths):
            if width <= 0 or width % self.groups:
                _fail(
                    f"{p}widths[{i}]",
                    width,
                    f"a positive multiple of unet.groups={self.groups}",
                    "change the width or unet.groups",
                )
        if self.kernel_size < 1 or self.kernel_size % 2 == 0:
            _fail(p + "kernel_size", self.kernel_size, "an odd positive integer")
        if self.attention_layers < 1:
            _fail(
                p + "attention_layers",
                self.attention_layers,
                "at least 1",
                "switch attention off with use_attention = false (the no_attention variant)",
            )
        if self.widths[-1] % self.attention_heads:
            _fail(
                p + "attention_heads",
                self.attention_heads,
                f"a divisor of the bottleneck width unet.widths[-1]={self.widths[-1]}",
            )
        _one_of(self, p, "conditioning", CONDITIONING)
        _one_of(self, p, "activation", ACTIVATIONS)

    @property
    def levels(self) -> int:
        return len(self.widths)


@dataclass(frozen=True)
class DiffusionConfig:
    """The noise schedule, the prediction target and classifier-free guidance."""

    num_train_timesteps: int = 1000
    beta_schedule: str = "squaredcos_cap_v2"
    beta_start: float = 1e-4
    """Only for the linear schedules."""
    beta_end: float = 0.02
    prediction_type: str = "sample"
    """What the denoiser predicts: `sample` (the clean future x0; Smooth L1 on it) or `epsilon`
    (the noise, as the paper, Smooth L1 on the noise; the `paper` config). At the budgets of a
    CPU x0 learns far sooner: the tiny traj-only model after 300 steps on the small bench
    scored CFS 98.2 against 16.5, best of 1 1.16 m against 1.98 m (docs/model.md)."""
    loss_balance: str = "groups"
    """How the loss weighs the target's channels when the future latents are denoised with the
    states: `channels` (the plain mean over all of them, as the paper: the 9 state channels get
    9/73 of the weight) or `groups` (the states and the latents half each, so the trajectory is
    not drowned by the 64 latent channels; the `tiny` and `cpu` configs)."""
    state_weight: float = 0.5
    """`groups` only: the share of the loss on the state channels (the latents get the rest)."""
    scaled_skip: bool = True
    """x0 prediction only (ignored for the noise prediction): the noisy input reaches the
    UNet's output layer scaled by c_skip(t) (`skip_data_std` its data scale), so the identity
    the output starts from copies x_t where the noise is low and fades where it is high.
    False: x_t joins at a constant learned weight that starts at the identity, right for the
    noise prediction but, for x0, a copy of the noise at high t that the model has to
    unlearn. True in the `tiny` and `cpu` configs."""
    skip_data_std: float = 0.5
    smooth_hz: float = 1.2
    """x0 prediction only (ignored for the noise prediction): the denoiser's output keeps only
    its DCT-II components along time up to this frequency (0: all), so every predicted future
    is smooth by construction. 1.2 Hz (13 components over 5 s) holds the synthetic walks'
    5 s futures to 1.6 cm on average (the 2 Hz gait bob is what goes) and, on the `cpu`
    model, cut the samples' jitter four-fold against 2.4 Hz at the same error
    (docs/training.md). 1.2 in the `tiny` and `cpu` configs."""
    state_target: str = "cv_offset"
    """What is denoised of the future states: `states` (the future in E(t) itself, as the
    paper; the `paper` and `ethucy` configs) or `cv_offset` (its offset from constant
    velocity: each future position less the current one plus i steps of the past's mean
    velocity over its last `cv_velocity_s`; the orientation channels as they are; the `tiny`
    and `cpu` configs). The predictor adds constant velocity back, so samples are in E(t)
    either way. On the full bench's data at 2,500 steps, with `offset_norm = step`, best of
    15 went from 0.591 to 0.360 m and the branch taken at forks from 73% to 82%
    (docs/training.md)."""
    offset_norm: str = "step"
    """`cv_offset` only: how the offsets are normalised: `channel` (one offset and scale a
    channel over every step, as the states) or `step` (one a channel and future step, so
    that the first steps' centimetres fill the denoiser's range as the last steps' metres
    do, and a sample cannot surge off at its start)."""
    cv_velocity_s: float = 0.5
    """`cv_offset` only: the span of the last past steps whose mean velocity is continued
    (0.5 s is a stride pair at a walk, so the gait's sway averages out)."""
    clip_sample: bool = True
    """Clamp the predicted clean sample to [-clip_sample_range, clip_sample_range] at each
    step, as Diffusion Policy: it keeps an imperfect eps model from running away at the noisy
    end of the chain. Train on min-max normalised data (`Normalizer.fit(..., "minmax")`)."""
    clip_sample_range: float = 1.0
    cfg_drop_prob: float = 0.1
    """Both conditions (past states and latent) are dropped for this share of training samples."""
    guidance_scale: float = 1.0
    """At sampling: eps_u + scale (eps_c - eps_u). 1 is the conditional model alone (one pass);
    below 1 it blends in the unconditional model, which widens the samples."""
    guidance_from_t: int = 0
    """Guidance only at the sampling steps whose timestep t is at least this (0: every step);
    below it the conditional model alone, one pass a step. Guidance in a limited interval
    (Kynkaanniemi et al. 2024): where the samples part ways is settled at the noisy end."""
    hybrid_ddim_steps: int = 20
    hybrid_ddpm_steps: int = 5
    """The hybrid sampler's defaults: n DDIM steps down to step k, then k DDPM steps."""
    ddim_steps: int = 30

    def __post_init__(self) -> None:
        p = "diffusion."
        _check_fields(self, p)
        _positive(self, p, "num_train_timesteps", "beta_start", "beta_end", "ddim_steps")
        _positive(self, p, "hybrid_ddim_steps", "clip_sample_range")
        if self.hybrid_ddpm_steps < 0:
            _fail(p + "hybrid_ddpm_steps", self.hybrid_ddpm_steps, "zero or positive")
        if self.beta_end <= self.beta_start:
            _fail(p + "beta_end", self.beta_end, f"above diffusion.beta_start={self.beta_start}")
        _one_of(self, p, "beta_schedule", BETA_SCHEDULES)
        _one_of(self, p, "prediction_type", PREDICTION_TYPES)
        _one_of(self, p, "loss_balance", LOSS_BALANCES)
        _one_of(self, p, "state_target", STATE_TARGETS)
        _one_of(self, p, "offset_norm", OFFSET_NORMS)
        _positive(self, p, "cv_velocity_s")
        if not 0.0 < self.state_weight < 1.0:
            _fail(p + "state_weight", self.state_weight, "between 0 and 1 (exclusive)")
        _positive(self, p, "skip_data_std")
        if self.smooth_hz < 0:
            _fail(p + "smooth_hz", self.smooth_hz, "zero (off) or positive")
        _unit_interval(self, p, "cfg_drop_prob")
        if self.guidance_scale < 0:
            _fail(p + "guidance_scale", self.guidance_scale, "zero or positive")
        if not 0 <= self.guidance_from_t < self.num_train_timesteps:
            _fail(
                p + "guidance_from_t",
                self.guidance_from_t,
                f"a timestep from 0 to {self.num_train_timesteps - 1}",
            )
        if self.guidance_scale != 1.0 and self.cfg_drop_prob == 0.0:
            _fail(
                p + "guidance_scale",
                self.guidance_scale,
                "1 when diffusion.cfg_drop_prob is 0 (no unconditional model is trained)",
                "set cfg_drop_prob above 0 or guidance_scale = 1",
            )
        t = self.num_train_timesteps
        if self.ddim_steps > t:
            _fail(p + "ddim_steps", self.ddim_steps, f"at most num_train_timesteps={t}")
        if self.hybrid_ddim_steps + self.hybrid_ddpm_steps > t:
            _fail(
                p + "hybrid_ddim_steps",
                self.hybrid_ddim_steps,
                f"with hybrid_ddpm_steps at most num_train_timesteps={t} in all",
            )


@dataclass(frozen=True)
class LSTMConfig:
    """The LSTM-VAE baseline (BASELINES.md): an LSTM encoder over the past states, an LSTM cell
    decoding the future auto-regressively, each step fed the previous predicted state, the past
    encoding and the VM latent."""

    hidden: int = 128
    layers: int = 1
    """Layers of the past encoder (the decoder is one LSTM cell of the same width)."""
    teacher_forcing: float = 0.5
    """Start of the share of decoder steps fed the true previous state in training; it decays
    linearly to 0 over the run (scheduled sampling)."""
    latent_samples: bool = True
    """Several futures come from latents drawn from the VAE posterior of the panorama (the
    model's only randomness); false: one deterministic future, repeated."""

    def __post_init__(self) -> None:
        p = "lstm."
        _check_fields(self, p)
        _positive(self, p, "hidden", "layers")
        _unit_interval(self, p, "teacher_forcing", closed=True)


@dataclass(frozen=True)
class CXAConfig:
    """The cascaded cross-attention transformer baseline of Qiu et al. 2022 (BASELINES.md):
    one encoder a modality (pose tokens, scene tokens), cascaded cross-attention, an
    auto-regressive decoder with greedy decoding in training as well."""

    d_model: int = 512
    heads: int = 4
    encoder_layers: int = 3
    decoder_layers: int = 3
    ff: int = 2048
    dropout: float = 0.1
    token_stride: int = 10
    """Steps a token: the 100 past and 100 future steps become 10 + 10 tokens, the decoded
    tokens are interpolated back to every step (linear in position and in ortho6d)."""

    def __post_init__(self) -> None:
        p = "cxa."
        _check_fields(self, p)
        _positive(self, p, "d_model", "heads", "encoder_layers", "decoder_layers", "ff")
        _positive(self, p, "token_stride")
        _unit_interval(self, p, "dropout")
        if self.d_model % self.heads:
            _fail(p + "heads", self.heads, f"a divisor of cxa.d_model={self.d_model}")


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation of the diffusion model (the VAE's are in VAEConfig)."""

    lr: float = 1e-4
    weight_decay: float = 1e-6
    batch_size: int = 256
    max_steps: int = 100_000
    warmup_steps: int = 500
    grad_clip_norm: float = 1.0
    ema_decay: float = 0.999
    """EMA of the weights used for sampling; the effective decay warms up as
    min(decay, (1 + n) / (10 + n)) over the first updates."""
    window_stride: int = 1
    """Frames between the starts of consecutive training windows (SPEC §5: overlapping, 1)."""
    val_every: int = 1000
    checkpoint_every: int = 1000
    mixed_precision: bool = True
    """bf16 autocast on CUDA (the diffusion model and the VAE; the loss terms in float32);
    ignored on the CPU."""
    num_workers: int = 2
    """VAE batches decoded ahead, each on its own thread, when the training panoramas are
    not held in memory (see `TrainRequest.panorama_cache_mb`); 0 decodes in the loop. The
    diffusion model's windows are built from cached latents and need none."""
    scale_augment: tuple[float, float] = (1.0, 1.0)
    """Each training window's positions (past and future, in its ego frame) multiplied by a
    factor drawn log-uniformly from this range: walkers faster or slower than the training
    set's. Trajectory-only models alone (the scene cannot be scaled with the path); (1, 1):
    off."""
    mirror_augment: bool = False
    """Half the training windows mirrored left to right in their ego frame (y -> -y, the
    headings with it). A model that sees the VM sees it mirrored too: the panorama's columns
    reversed, and the VM latents those of the mirrored panoramas (encoded once per VAE into
    the run's latent cache, as the others)."""

    def __post_init__(self) -> None:
        p = "train."
        _check_fields(self, p)
        _positive(self, p, "lr", "batch_size", "max_steps", "window_stride", "val_every")
        _positive(self, p, "checkpoint_every", "grad_clip_norm")
        for name in ("weight_decay", "warmup_steps", "num_workers"):
            if getattr(self, name) < 0:
                _fail(p + name, getattr(self, name), "zero or positive")
        lo, hi = self.scale_augment if len(self.scale_augment) == 2 else (0.0, 0.0)
        if not 0 < lo <= hi:
            _fail(p + "scale_augment", self.scale_augment, "[low, high] with 0 < low <= high")
        _unit_interval(self, p, "ema_decay")

    @property
    def augments(self) -> bool:
        """Whether training windows are scaled or mirrored."""
        return self.scale_augment != (1.0, 1.0) or self.mirror_augment


@dataclass(frozen=True)
class ModelConfig:
    """Everything that decides a trained trajectory model (saved in every checkpoint)."""

    name: str = "cpu"
    """The named base it came from (`tiny`, `cpu`, `paper`) or a label of one's own."""
    variant: str = "diffusion"
    """The model variant: `diffusion` (the full model) or an ablation of VARIANTS."""
    past_steps: int = 100
    """Past states t-P+1 .. t the model is conditioned on (5 s at 20 Hz)."""
    future_steps: int = 100
    """Future states t+1 .. t+F it predicts."""
    rate_hz: float = 20.0
    state_dim: int = 9
    """Position xyz (m) and ortho6d (SPEC §5)."""
    latent_dim: int = 64
    """Size of the VAE latent of a panorama."""
    use_panorama: bool = True
    """Condition on the current panorama's latent (false: trajectory only)."""
    use_semantics: bool = True
    """The VAE sees the class channel (false: the RGBD-only ablation)."""
    predict_latents: bool = True
    """Denoise the future latents with the states: target (F, state_dim + latent_dim); false:
    (F, state_dim), the no-VM-prediction ablation."""
    use_attention: bool = True
    """Transformer encoder blocks between the UNet's down and up paths."""
    vae: VAEConfig = field(default_factory=VAEConfig)
    unet: UNetConfig = field(default_factory=UNetConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    lstm: LSTMConfig = field(default_factory=LSTMConfig)
    cxa: CXAConfig = field(default_factory=CXAConfig)

    def __post_init__(self) -> None:
        _check_fields(self)
        sections: tuple[tuple[str, type], ...] = (
            ("vae", VAEConfig),
            ("unet", UNetConfig),
            ("diffusion", DiffusionConfig),
            ("train", TrainConfig),
            ("lstm", LSTMConfig),
            ("cxa", CXAConfig),
        )
        for f, cls in sections:
            if not isinstance(getattr(self, f), cls):
                _fail(f, getattr(self, f), f"a {cls.__name__}")
        if not self.name or not self.name.replace("-", "_").replace(".", "_").isidentifier():
            _fail("name", self.name, "a short name of letters, digits, '_', '-' or '.'")
        _one_of(self, "", "variant", tuple(VARIANTS))
        _positive(self, "", "past_steps", "future_steps", "rate_hz", "state_dim", "latent_dim")
        factor = 2 ** (self.unet.levels - 1)
        if self.family == "cxa":
            stride = self.cxa.token_stride
            for name in ("past_steps", "future_steps"):
                if getattr(self, name) % stride:
                    raise ConfigError(
                        f"{name}={getattr(self, name)} is not a multiple of cxa.token_stride="
                        f"{stride} (steps a token); choose a token_stride that divides both "
                        f"past_steps={self.past_steps} and future_steps={self.future_steps}"
                    )
        if self.family == "diffusion" and self.future_steps % factor:
            fits = [
                lv for lv in range(1, self.unet.levels) if self.future_steps % 2 ** (lv - 1) == 0
            ]
            best = max(fits) if fits else 1
            up = -(-self.future_steps // factor) * factor
            raise ConfigError(
                f"future_steps={self.future_steps} cannot be down-sampled by the UNet's "
                f"{self.unet.levels} levels (it halves the horizon {self.unet.levels - 1} times, "
                f"so it needs a multiple of {factor}); use unet.widths with at most {best} "
                f"entries, or future_steps = {up}"
            )
        if self.denoises_offsets and self.past_steps < 2:
            raise ConfigError(
                f"diffusion.state_target = cv_offset needs past_steps >= 2 (a velocity), got "
                f"past_steps={self.past_steps}; use a longer past or state_target = states"
            )
        if self.predict_latents and not self.use_panorama:
            raise ConfigError(
                "predict_latents = true needs use_panorama = true (future latents come from the "
                "panoramas); set predict_latents = false for a trajectory-only model"
            )
        if self.train.scale_augment != (1.0, 1.0) and self.use_panorama:
            raise ConfigError(
                "train.scale_augment changes a window's path but not its panorama (a scene "
                "cannot be scaled with the path): it needs a trajectory-only model "
                "(use_panorama = false); set scale_augment = [1.0, 1.0] (mirror_augment "
                "mirrors the panorama with the path and works with either)"
            )
        if self.train.scale_augment[1] > 1.0 and self.diffusion.clip_sample:
            raise ConfigError(
                f"train.scale_augment up to {self.train.scale_augment[1]} takes positions past the "
                "[-1, 1] box that diffusion.clip_sample = true clips samples to; set clip_sample "
                "= false (standard normalisation) or keep the factor at 1 or below"
            )
        for key, want in VARIANTS[self.variant].items():
            if getattr(self, key) != want:
                raise ConfigError(
                    f"variant {self.variant!r} means {key} = {json.dumps(want)}, got "
                    f"{json.dumps(getattr(self, key))}; drop the override or choose another variant"
                )

    # --- derived sizes ------------------------------------------------------------------------

    @property
    def family(self) -> str:
        """The kind of model: `diffusion` (the full model and its ablations) or a baseline of
        BASELINES (`cv`, `lstm`, `cxa`); it is the checkpoint's kind too."""
        return self.variant if self.variant in BASELINES else "diffusion"

    @property
    def temporal_basis(self) -> int:
        """DCT components the x0 denoiser's output keeps along time (`diffusion.smooth_hz`
        over the future's duration); 0: all (no projection)."""
        d = self.diffusion
        if d.prediction_type != "sample" or d.smooth_hz <= 0:
            return 0
        k = math.floor(2.0 * d.smooth_hz * self.future_steps / self.rate_hz) + 1
        return k if k < self.future_steps else 0

    @property
    def target_channels(self) -> int:
        """Channels of the denoised sequence: state_dim (+ latent_dim)."""
        return self.state_dim + (self.latent_dim if self.predict_latents else 0)

    @property
    def panorama_channels(self) -> int:
        """Channels the VAE sees: R, G, B, D and the one-hot classes unless RGBD-only."""
        return 4 + (NUM_CLASSES if self.use_semantics else 0)

    @property
    def denoises_offsets(self) -> bool:
        """Whether the model denoises the future's offsets from constant velocity (a
        diffusion model with `diffusion.state_target = cv_offset`; targets.py)."""
        return self.family == "diffusion" and self.diffusion.state_target == "cv_offset"

    @property
    def cv_velocity_steps(self) -> int:
        """Past steps whose mean velocity `cv_offset` continues: `diffusion.cv_velocity_s` at
        `rate_hz`, at least 1 and at most past_steps - 1."""
        k = round(self.diffusion.cv_velocity_s * self.rate_hz)
        return max(1, min(k, self.past_steps - 1))

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz

    # --- serialisation ------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable nested dict (tuples as lists)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))

    def hash(self) -> str:
        """A stable hash of every setting (16 hex digits)."""
        return hashlib.sha256(self.to_json().encode()).hexdigest()[:16]

    def diff(self, other: ModelConfig) -> list[str]:
        """The fields that differ, as 'unet.widths: [64, 128] != [32, 64]'."""
        return _diff(self.to_dict(), other.to_dict(), "")

    def replace(self, **changes: Any) -> ModelConfig:
        """A copy with top-level fields (or whole sections) replaced, validated again."""
        return dataclasses.replace(self, **changes)

    def override(self, data: Mapping[str, Any]) -> ModelConfig:
        """A copy with the fields of a nested mapping (as a TOML file has them) replaced.

        An unknown field or section is refused, naming it and the valid ones.
        """
        return _override(self, data, "")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ModelConfig:
        """The config saved by `to_dict` (every field present). A field that a saved config
        lacks takes the value that reproduces what the config meant when it was saved (the
        behaviour before the field existed: `SAVED_BEFORE`), else its default, so an older
        checkpoint never runs with a newer default."""
        filled = {k: dict(v) if isinstance(v, Mapping) else v for k, v in data.items()}
        for dotted, value in SAVED_BEFORE.items():
            section, name = dotted.split(".")
            if isinstance(filled.get(section), dict):
                filled[section].setdefault(name, value)
        return _override(cls(), filled, "")


SAVED_BEFORE: dict[str, Any] = {
    "diffusion.loss_balance": "channels",
    "diffusion.scaled_skip": False,
    "diffusion.smooth_hz": 0.0,
    "train.scale_augment": (1.0, 1.0),
    "train.mirror_augment": False,
    "diffusion.state_target": "states",
    "diffusion.offset_norm": "channel",
}
"""Fields added after configs were first saved, with the value that gives the behaviour a
saved config had before them (the plain mean loss, the constant input skip, no smoothing,
the future states denoised as they are)."""


def _diff(a: Mapping[str, Any], b: Mapping[str, Any], prefix: str) -> list[str]:
    out: list[str] = []
    for key in sorted(set(a) | set(b)):
        va, vb = a.get(key), b.get(key)
        if isinstance(va, Mapping) and isinstance(vb, Mapping):
            out += _diff(va, vb, f"{prefix}{key}.")
        elif va != vb:
            out.append(f"{prefix}{key}: {json.dumps(va)} != {json.dumps(vb)}")
    return out


def _override(obj: _T, data: Mapping[str, Any], prefix: str) -> _T:
    if not isinstance(data, Mapping):
        raise ConfigError(f"[{prefix.rstrip('.')}] must be a table, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(obj)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        where = f" in [{prefix.rstrip('.')}]" if prefix else ""
        raise ConfigError(
            f"unknown config field(s) {', '.join(prefix + u for u in unknown)}{where}; "
            f"valid fields are {', '.join(sorted(fields))}"
        )
    changes: dict[str, Any] = {}
    for key, value in data.items():
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            changes[key] = _override(current, value, f"{prefix}{key}.")
        else:
            changes[key] = value
    try:
        return dataclasses.replace(obj, **changes)  # type: ignore[type-var]
    except TypeError as exc:  # pragma: no cover - fields are checked above
        raise ConfigError(f"bad config: {exc}") from None


# --- named configs and variants -------------------------------------------------------------

VARIANTS: dict[str, dict[str, Any]] = {
    "diffusion": {},
    "no_attention": {"use_attention": False},
    "rgbd_only": {"use_semantics": False},
    "no_vm_prediction": {"predict_latents": False},
    "markov_past": {"past_steps": 3},
    "traj_only": {"use_panorama": False, "predict_latents": False},
    "cv": {"use_panorama": False, "predict_latents": False},
    "lstm": {"predict_latents": False},
    "cxa": {"predict_latents": False},
}
"""The paper's model and its ablations (Table 2), and the baselines (Table 1): the fields each
one fixes."""

BASELINES = ("cv", "lstm", "cxa")
"""Variants that are not the diffusion model: constant velocity (no training), the LSTM-VAE and
the CXA transformer, each in its own module of `egonav_model.baselines`."""
DIFFUSION_VARIANTS = tuple(v for v in VARIANTS if v not in BASELINES)
"""The diffusion model and its ablations."""


def _tiny() -> ModelConfig:
    return ModelConfig(
        name="tiny",
        vae=VAEConfig(widths=(8, 16, 16, 16), batch_size=4, max_steps=300, lr=3e-3),
        unet=UNetConfig(
            widths=(32, 64),
            groups=8,
            blocks_per_level=1,
            attention_layers=1,
            attention_heads=2,
            cond_dim=64,
        ),
        train=TrainConfig(
            lr=1e-3,
            batch_size=8,
            max_steps=500,
            warmup_steps=0,
            ema_decay=0.99,
            val_every=100,
            checkpoint_every=100,
            num_workers=0,
        ),
        lstm=LSTMConfig(hidden=32),
        cxa=CXAConfig(d_model=32, heads=2, encoder_layers=1, decoder_layers=1, ff=64),
    )


def _cpu() -> ModelConfig:
    return ModelConfig(
        name="cpu",
        # sized for 2 CPU cores: VAE and diffusion trained in 20 minutes together. The
        # VAE: a 4 x 4 patch embedding and head (nothing convolved at full resolution) and
        # SiLU, a step 4.6x cheaper than (16, 32, 64, 64) with strides (2, 2, 3, 3) and Mish,
        # and no worse for the same training time; SiLU in the UNet too (docs/benchmarks.md)
        vae=VAEConfig(
            widths=(32, 48, 64),
            strides=(4, 3, 3),
            patchify=True,
            activation="silu",
            batch_size=16,
            max_steps=2000,
        ),
        # guidance below 1 at the noisy end widens the samples: on eight 60 s validation
        # walks the 6000-step model's samples covered the branch taken at 69% of fork windows
        # against 58% unguided, best of 15 0.433 m against 0.475 m, best of 1 unchanged
        # (docs/training.md); six of the 25 hybrid steps take the second pass
        diffusion=DiffusionConfig(guidance_scale=0.3, guidance_from_t=750),
        unet=UNetConfig(
            widths=(48, 96),
            kernel_size=3,
            blocks_per_level=1,
            attention_layers=1,
            attention_heads=4,
            cond_dim=128,
            activation="silu",
        ),
        train=TrainConfig(
            lr=3e-4,
            batch_size=64,
            max_steps=6000,
            warmup_steps=200,
            ema_decay=0.999,
            val_every=500,
            checkpoint_every=500,
            # half the windows mirrored, scene and all: on 8 validation walks (138 fork
            # windows) every open branch followed at 46% of fork windows against 34%, best of
            # 15 0.400 m against 0.417 m, best of 1 0.727 against 0.706 m (docs/training.md)
            mirror_augment=True,
        ),
        lstm=LSTMConfig(hidden=128),
        cxa=CXAConfig(d_model=128, heads=4, encoder_layers=2, decoder_layers=2, ff=256),
    )


def _paper() -> ModelConfig:
    return ModelConfig(
        name="paper",
        diffusion=DiffusionConfig(
            prediction_type="epsilon",
            loss_balance="channels",
            scaled_skip=False,
            smooth_hz=0.0,
            state_target="states",
        ),
        vae=VAEConfig(widths=(64, 128, 256, 256), batch_size=64, max_steps=100_000),
        unet=UNetConfig(
            widths=(256, 512, 1024),
            blocks_per_level=2,
            attention_layers=4,
            attention_heads=8,
            cond_dim=256,
        ),
        train=TrainConfig(
            lr=1e-4,
            batch_size=256,
            max_steps=300_000,
            warmup_steps=1000,
            ema_decay=0.9999,
            val_every=2000,
            checkpoint_every=2000,
            num_workers=8,
        ),
    )


def _ethucy() -> ModelConfig:
    """The trajectory-only model of the ETH/UCY protocol (docs/ethucy.md): the field's
    horizons at the annotations' own rate, 8 past steps (3.2 s) and 12 future (4.8 s) at
    2.5 Hz, no panorama; a two-level UNet (12 -> 6), sized so that the five leave-one-out
    scenes train and are scored within the bench's hour on two CPU cores."""
    return ModelConfig(
        name="ethucy",
        variant="traj_only",
        past_steps=8,
        future_steps=12,
        rate_hz=2.5,
        use_panorama=False,
        predict_latents=False,
        unet=UNetConfig(
            widths=(32, 64),
            kernel_size=3,
            blocks_per_level=1,
            attention_layers=1,
            attention_heads=2,
            cond_dim=64,
            activation="silu",
        ),
        # standard normalisation (no clipping): the lateral spread, where the futures differ,
        # is a tenth of the min-max range; the default sampler is 20 DDIM steps (chosen on the
        # validation windows of zara1 and eth over 10 and 15: docs/ethucy.md)
        diffusion=DiffusionConfig(
            prediction_type="sample",
            scaled_skip=False,
            smooth_hz=0.0,
            state_target="states",
            clip_sample=False,
            hybrid_ddim_steps=20,
            hybrid_ddpm_steps=0,
            ddim_steps=20,
        ),
        # mirrored windows (left-right in the ego frame): a zara1 and eth trial gained 2-20 mm
        # of FDE; 6000 steps another 0-6 mm (docs/ethucy.md)
        train=TrainConfig(
            lr=1e-3,
            batch_size=128,
            max_steps=6000,
            warmup_steps=100,
            ema_decay=0.999,
            val_every=500,
            checkpoint_every=500,
            num_workers=0,
            mirror_augment=True,
        ),
        lstm=LSTMConfig(hidden=64),
        cxa=CXAConfig(
            d_model=64, heads=4, encoder_layers=1, decoder_layers=1, ff=128, token_stride=4
        ),
    )


_NAMED = {"tiny": _tiny, "cpu": _cpu, "paper": _paper, "ethucy": _ethucy}
CONFIG_NAMES = tuple(_NAMED)


def named_config(name: str) -> ModelConfig:
    """One of the named configs: `tiny`, `cpu`, `paper` or `ethucy`."""
    try:
        return _NAMED[name]()
    except KeyError:
        raise ConfigError(
            f"unknown config {name!r}; the named configs are {', '.join(CONFIG_NAMES)} "
            "(or give a .toml file)"
        ) from None


def model_config(variant: str, base: ModelConfig | str = "cpu") -> ModelConfig:
    """The model `variant` (`diffusion` or an ablation of VARIANTS) at the size of `base`."""
    cfg = named_config(base) if isinstance(base, str) else base
    if variant not in VARIANTS:
        raise ConfigError(
            f"unknown model variant {variant!r}; the variants are {', '.join(VARIANTS)}"
        )
    undo: dict[str, Any] = {}
    if cfg.variant != "diffusion":  # undo the fixes of the variant it already is
        defaults = _NAMED[cfg.name]() if cfg.name in _NAMED else ModelConfig()
        undo = {key: getattr(defaults, key) for key in VARIANTS[cfg.variant]}
    changes = {**undo, **VARIANTS[variant]}
    return dataclasses.replace(cfg, variant=variant, **changes)


def load_config(source: str | Path, base: str = "cpu", variant: str | None = None) -> ModelConfig:
    """A named config (`tiny`, `cpu`, `paper`) or a TOML file overriding a named base.

    The file's `base` key (default `base`) names the config it changes, its `variant` key (or
    the `variant` argument, which wins) the model; every other key overrides a field.
    """
    text = str(source)
    if not text.endswith(".toml") and text in _NAMED:
        cfg = named_config(text)
        return model_config(variant, cfg) if variant else cfg
    path = Path(source)
    if path.suffix != ".toml":
        raise ConfigError(
            f"unknown config {text!r}; give one of {', '.join(CONFIG_NAMES)} or a .toml file"
        )
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file {text!r} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {text!r} is not valid TOML: {exc}") from None
    base_name = data.pop("base", base)
    if not isinstance(base_name, str):
        raise ConfigError(f"base in {text!r} must be a config name, got {base_name!r}")
    file_variant = data.pop("variant", None)
    chosen = variant or file_variant
    cfg = named_config(base_name)
    if chosen is not None:
        if not isinstance(chosen, str):
            raise ConfigError(f"variant in {text!r} must be a name, got {chosen!r}")
        cfg = model_config(chosen, cfg)
    return cfg.override(data)
