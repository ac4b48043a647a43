"""The denoiser: a 1-D conditional UNet over the future steps, with transformer encoder blocks
(multi-head self-attention) between its down and up paths (EgoNav, Sec. III-E and Fig. 4).

The layout is Diffusion Policy's `ConditionalUnet1D`: residual blocks of two 1-D convolutions
(GroupNorm, Mish or SiLU: `unet.activation`), a strided convolution down and a transposed one
up, skip connections by concatenation. As the paper, the conditions (the past states, the
current panorama latent and the diffusion timestep) are embedded, and every down, up and
attention block adds a linear map of them to its output activation (`conditioning = "add"`;
`"film"` scales and shifts instead). Classifier-free guidance replaces the past and latent
embeddings of a sample with learned null embeddings where `keep_cond` is false.

The condition enters the network only through those per-block linear maps
(`block_conditions`), so a sampler can compute them outside the network and pass each step's
list to `forward(..., condition=...)`: the past and latent do not change across the denoising
steps (`embed_context` runs once a sample call) and one step's condition is the same for every
sample of a window (computed once a window, then repeated); `TrajectoryDiffusion.sample` does
this.
"""

from __future__ import annotations

import math
import typing
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from .config import UNetConfig
from .errors import ShapeError

__all__ = ["ConditionalUnet1D", "activation", "sinusoidal_embedding"]


def activation(name: str) -> nn.Module:
    """The activation module called `name` (`mish` or `silu`, `UNetConfig.activation`)."""
    if name == "mish":
        return nn.Mish()
    if name == "silu":
        return nn.SiLU()
    raise ValueError(f"unknown activation {name!r}; use mish or silu")  # config-checked


def sinusoidal_embedding(x: Tensor, dim: int, max_period: float = 10_000.0) -> Tensor:
    """(N,) positions or timesteps -> (N, dim) sines and cosines (Vaswani et al. 2017)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=x.device) / half)
    args = x.float()[:, None] * freqs[None, :]
    emb = torch.cat([args.sin(), args.cos()], dim=1)
    return nn.functional.pad(emb, (0, dim % 2))


def _rows(x: Tensor) -> Tensor:
    """(B, T, C) -> the same memory as (B, C, 1, T) in channels-last layout: one image row a
    sequence, its channels innermost (a view where `x` is contiguous)."""
    return x.transpose(1, 2).unsqueeze(2).contiguous(memory_format=torch.channels_last)


def _sequence(x: Tensor) -> Tensor:
    """(B, C, 1, T) channels-last -> (B, T, C) (a view)."""
    return x.squeeze(2).transpose(1, 2)


class _RowConv1d(nn.Conv1d):
    """A `Conv1d` (the same parameters) that takes (B, C, 1, T) channels-last and runs as the
    2-D convolution of one row. oneDNN's channels-last convolution is what makes this worth
    it: the `cpu` config's UNet forward takes 13% less time than with (B, C, T) `conv1d`."""

    def forward(self, x: Tensor) -> Tensor:
        return nn.functional.conv2d(
            x,
            self.weight.unsqueeze(2),
            self.bias,
            (1, self.stride[0]),
            (0, typing.cast(tuple[int], self.padding)[0]),
        )


class _RowConvTranspose1d(nn.ConvTranspose1d):
    """A `ConvTranspose1d` on (B, C, 1, T) channels-last, as `_RowConv1d`."""

    def forward(self, x: Tensor, output_size: list[int] | None = None) -> Tensor:
        if output_size is not None:  # the UNet never asks; the 1-D module's option is not kept
            raise NotImplementedError("_RowConvTranspose1d takes no output_size")
        return nn.functional.conv_transpose2d(
            x,
            self.weight.unsqueeze(2),
            self.bias,
            (1, self.stride[0]),
            (0, typing.cast(tuple[int], self.padding)[0]),
            (0, self.output_padding[0]),
        )


class _ConvBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> activation; (B, C_in, 1, T) -> (B, C_out, 1, T), channels-last
    (the UNet's layout: `_rows`)."""

    def __init__(self, c_in: int, c_out: int, kernel: int, groups: int, act: str) -> None:
        super().__init__(
            _RowConv1d(c_in, c_out, kernel, padding=kernel // 2),
            nn.GroupNorm(groups, c_out),
            activation(act),
        )


class _CondResBlock(nn.Module):
    """Two conv blocks; the condition is mapped by a linear layer (`cond`, applied by the UNet:
    `block_conditions`) and added to (or, FiLM, scales and shifts) the first one's output
    activation; a residual connection around."""

    def __init__(
        self, c_in: int, c_out: int, cond_dim: int, kernel: int, groups: int, mode: str, act: str
    ) -> None:
        super().__init__()
        self.film = mode == "film"
        self.block1 = _ConvBlock(c_in, c_out, kernel, groups, act)
        self.block2 = _ConvBlock(c_out, c_out, kernel, groups, act)
        self.cond = nn.Sequential(
            activation(act), nn.Linear(cond_dim, c_out * (2 if self.film else 1))
        )
        self.residual = _RowConv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: Tensor, cond: Tensor) -> Tensor:
        """x: (B, C_in, 1, T) channels-last, cond: this block's condition `self.cond(c)`,
        (B, C_out [x 2]) -> (B, C_out, 1, T) channels-last."""
        h = self.block1(x)
        c = cond[:, :, None, None]
        if self.film:
            scale, shift = c.chunk(2, dim=1)
            h = h * (1 + scale) + shift
        else:
            h = h + c
        return self.block2(h) + self.residual(x)


class _Stage(nn.ModuleList):
    """Residual blocks applied in turn, each with its condition."""

    def forward(self, x: Tensor, conds: Sequence[Tensor]) -> Tensor:
        """x: (B, C_in, 1, T), conds: each block's condition, in order -> (B, C_out, 1, T)."""
        for block, cond in zip(self, conds, strict=True):
            x = block(x, cond)
        return x


class _SelfAttention(nn.Module):
    """Multi-head self-attention over the time steps: PyTorch's fused SDPA kernel on a GPU;
    on the CPU the plain softmax(q k^T / sqrt(d)) v, which for the UNet's 25-50 tokens takes
    half the time of the CPU flash kernel, forward and backward (the same numbers)."""

    def __init__(self, width: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(width, 3 * width)
        self.out = nn.Linear(width, width)

    def forward(self, x: Tensor) -> Tensor:
        """x: (B, T, C) -> (B, T, C)."""
        b, t, c = x.shape
        q, k, v = self.qkv(x).view(b, t, 3, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        if x.device.type == "cpu":
            scores = (q * (q.shape[-1] ** -0.5)) @ k.transpose(-1, -2)
            y = torch.softmax(scores, dim=-1) @ v
        else:
            y = nn.functional.scaled_dot_product_attention(q, k, v)
        return self.out(y.transpose(1, 2).reshape(b, t, c))


class _CondAttentionBlock(nn.Module):
    """A pre-norm transformer encoder block (self-attention, feed-forward) over the time steps;
    the condition, through a linear layer, is added to its output activation."""

    def __init__(self, width: int, heads: int, ff_mult: int, cond_dim: int, act: str) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(width)
        self.attn = _SelfAttention(width, heads)
        self.norm2 = nn.LayerNorm(width)
        self.ff = nn.Sequential(
            nn.Linear(width, ff_mult * width), nn.GELU(), nn.Linear(ff_mult * width, width)
        )
        self.cond = nn.Sequential(activation(act), nn.Linear(cond_dim, width))

    def forward(self, tokens: Tensor, cond: Tensor) -> Tensor:
        """tokens: (B, T, C), cond: this block's condition `self.cond(c)`, (B, C) ->
        (B, T, C)."""
        x = tokens + self.attn(self.norm1(tokens))
        x = x + self.ff(self.norm2(x))
        return x + cond[:, None, :]


def dct_basis(length: int, components: int) -> Tensor:
    """The first `components` orthonormal DCT-II basis vectors over `length` steps, (K, T):
    row k is sqrt(2 / T) cos(pi k (t + 1/2) / T) (row 0 scaled to sqrt(1 / T))."""
    t = torch.arange(length, dtype=torch.float64) + 0.5
    k = torch.arange(components, dtype=torch.float64)[:, None]
    basis = torch.cos(torch.pi * k * t / length) * (2.0 / length) ** 0.5
    basis[0] /= 2.0**0.5
    return basis.float()


class ConditionalUnet1D(nn.Module):
    """Noise prediction eps(x_t, t | past, latent) over a (B, T, C) sequence.

    `in_channels` is the target's channels (state_dim, or state_dim + latent_dim);
    `past_steps * state_dim` numbers of past states and `latent_dim` numbers of the current
    latent (0: no panorama condition) are the conditions.
    """

    def __init__(
        self,
        in_channels: int,
        horizon: int,
        past_steps: int,
        state_dim: int,
        latent_dim: int,
        config: UNetConfig,
        use_attention: bool = True,
        input_skip: Tensor | None = None,
        temporal_basis: int = 0,
    ) -> None:
        super().__init__()
        factor = 2 ** (config.levels - 1)
        if horizon % factor:
            raise ShapeError(
                f"horizon {horizon} is not a multiple of {factor}, which the UNet's "
                f"{config.levels} levels need; change unet.widths or the horizon"
            )
        self.in_channels = in_channels
        self.horizon = horizon
        self.past_steps = past_steps
        self.state_dim = state_dim
        self.latent_dim = latent_dim
        self.blocks_per_level = config.blocks_per_level
        d = config.cond_dim
        k, g, mode, act = config.kernel_size, config.groups, config.conditioning, config.activation

        self.time_embed = nn.Sequential(nn.Linear(d, 2 * d), activation(act), nn.Linear(2 * d, d))
        self.past_embed = nn.Sequential(
            nn.Linear(past_steps * state_dim, 2 * d), activation(act), nn.Linear(2 * d, d)
        )
        self.null_past = nn.Parameter(torch.zeros(d))
        if latent_dim:
            self.latent_embed: nn.Module | None = nn.Sequential(
                nn.Linear(latent_dim, 2 * d), activation(act), nn.Linear(2 * d, d)
            )
            self.null_latent: nn.Parameter | None = nn.Parameter(torch.zeros(d))
        else:
            self.latent_embed, self.null_latent = None, None
        cond_dim = d * (3 if latent_dim else 2)
        # unit-scale condition: each block's linear map then starts at the activations' scale
        # instead of the ~0.1 that stacked default-initialised layers leave (slow to learn)
        self.cond_norm = nn.LayerNorm(cond_dim)

        widths = config.widths
        chans = [in_channels, *widths]
        self.down = nn.ModuleList()
        self.downsample = nn.ModuleList()
        for level in range(config.levels):
            blocks = _Stage(
                _CondResBlock(
                    chans[level] if b == 0 else chans[level + 1],
                    chans[level + 1],
                    cond_dim,
                    k,
                    g,
                    mode,
                    act,
                )
                for b in range(config.blocks_per_level)
            )
            self.down.append(blocks)
            last = level == config.levels - 1
            self.downsample.append(
                nn.Identity() if last else _RowConv1d(widths[level], widths[level], 3, 2, 1)
            )
        self.mid = _CondResBlock(widths[-1], widths[-1], cond_dim, k, g, mode, act)
        n_attn = config.attention_layers if use_attention else 0
        self.attention = nn.ModuleList(
            _CondAttentionBlock(
                widths[-1], config.attention_heads, config.attention_ff_mult, cond_dim, act
            )
            for _ in range(n_attn)
        )
        tokens = horizon // factor
        pos = sinusoidal_embedding(torch.arange(tokens), widths[-1])
        self.register_buffer("positions", pos.T[None], persistent=False)  # (1, C, T')

        self.up = nn.ModuleList()
        self.upsample = nn.ModuleList()
        for level in reversed(range(config.levels - 1)):
            c_deep, c_out = widths[level + 1], widths[level]
            self.upsample.append(_RowConvTranspose1d(c_deep, c_deep, 4, 2, 1))
            blocks = _Stage(
                _CondResBlock(c_deep + c_out if b == 0 else c_out, c_out, cond_dim, k, g, mode, act)
                for b in range(config.blocks_per_level)
            )
            self.up.append(blocks)
        # x_t itself joins the last features: eps is mostly x_t at high noise, and a first
        # level narrower than the target's channels could not carry it through the UNet
        self.head = nn.Sequential(
            _ConvBlock(widths[0], widths[0], k, g, act),
        )
        self.out = _RowConv1d(widths[0] + in_channels, in_channels, 1)
        # x0 prediction: x_t joins scaled by c_skip(t) (a table over the timesteps), so that
        # the identity it starts from copies x_t where the noise is low and fades out where it
        # is high; without it (the noise prediction) x_t joins as it is
        if input_skip is not None:
            self.register_buffer("input_skip", input_skip.float().clone(), persistent=False)
        else:
            self.input_skip = None
        # the output projected on the `temporal_basis` slowest DCT-II components along time
        # (0: not): a smooth future by construction, whatever the noise the input carries
        self.temporal_basis = temporal_basis
        if temporal_basis:
            if not 0 < temporal_basis <= horizon:
                raise ShapeError(
                    f"temporal_basis {temporal_basis} is not in 1..{horizon} (the horizon)"
                )
            basis = dct_basis(horizon, temporal_basis)
            self.register_buffer("projection", basis.T @ basis, persistent=False)  # (T, T)
        else:
            self.projection = None
        with torch.no_grad():  # eps = x_t (right at the noisy end) plus the features' part
            # The features keep PyTorch's default initialisation: zeroing them (as before)
            # made the output exactly x_t at init, blind to the condition, and gave the whole
            # UNet a zero gradient on the first step (measured: no faster, no better).
            self.out.weight[:, widths[0] :].zero_()
            self.out.weight[:, widths[0] :, 0].copy_(torch.eye(in_channels))
            if self.out.bias is not None:
                self.out.bias.zero_()

    def embed_condition(
        self,
        timestep: Tensor,
        past: Tensor,
        latent: Tensor | None,
        keep_cond: Tensor | None = None,
    ) -> Tensor:
        """The global condition (B, D): timestep (B,), past (B, P, S), latent (B, L) or None,
        keep_cond (B,) bool (false: that sample's past and latent become the null embedding)."""
        return self.condition_from_context(timestep, self.embed_context(past, latent, keep_cond))

    def condition_from_context(self, timestep: Tensor, context: Tensor) -> Tensor:
        """The global condition (B, D) from the timestep, (B,) or (1,) for one timestep of
        every row, and the embedded past and latent of `embed_context` (B, D - cond_dim)."""
        time_e = self.time_embed(sinusoidal_embedding(timestep, self.null_past.shape[0]))
        time_e = time_e.expand(context.shape[0], -1)
        return self.cond_norm(torch.cat([time_e, context], dim=1))

    def embed_context(
        self, past: Tensor, latent: Tensor | None, keep_cond: Tensor | None = None
    ) -> Tensor:
        """The part of the condition that does not depend on the timestep: the past (B, P, S)
        and latent (B, L) embeddings, concatenated (B, cond_dim [x 2]); keep_cond (B,) bool
        (false: that sample's become the null embeddings)."""
        b = past.shape[0]
        parts = []
        past_e = self.past_embed(past.reshape(b, -1))
        if keep_cond is not None:
            past_e = torch.where(keep_cond[:, None], past_e, self.null_past.to(past_e.dtype))
        parts.append(past_e)
        if self.latent_embed is not None and self.null_latent is not None:
            if latent is None:
                raise ShapeError(
                    "this model is conditioned on the panorama latent; pass latent (B, "
                    f"{self.latent_dim})"
                )
            lat_e = self.latent_embed(latent)
            if keep_cond is not None:
                lat_e = torch.where(keep_cond[:, None], lat_e, self.null_latent.to(lat_e.dtype))
            parts.append(lat_e)
        return torch.cat(parts, dim=1) if len(parts) > 1 else parts[0]

    def _conditioned_blocks(self) -> list[nn.Module]:
        """Every block that takes the condition, in the order `forward` runs them."""
        down = [blk for stage in self.down for blk in typing.cast(_Stage, stage)]
        up = [blk for stage in self.up for blk in typing.cast(_Stage, stage)]
        return [*down, self.mid, *self.attention, *up]

    def block_conditions(self, cond: Tensor) -> list[Tensor]:
        """The global condition (N, D) of `embed_condition` -> each conditioned block's own
        linear map of it, (N, C_block) each, in the order `forward` takes them."""
        blocks = typing.cast(list[_CondResBlock | _CondAttentionBlock], self._conditioned_blocks())
        return [blk.cond(cond) for blk in blocks]

    def forward(
        self,
        sample: Tensor,
        timestep: Tensor | int,
        past: Tensor,
        latent: Tensor | None = None,
        keep_cond: Tensor | None = None,
        *,
        condition: Sequence[Tensor] | None = None,
    ) -> Tensor:
        """sample: (B, T, C) noisy target, timestep: (B,) or int, past: (B, P, S),
        latent: (B, L) or None, keep_cond: (B,) bool or None -> predicted noise (B, T, C).

        `condition`: this call's `block_conditions` computed beforehand (each (B, C_block));
        then timestep, past, latent and keep_cond are taken as embedded in it (only the
        shapes are checked), as the sample loop does to embed every step's condition once."""
        b, t, c = sample.shape
        if (t, c) != (self.horizon, self.in_channels):
            raise ShapeError(
                f"sample has shape {tuple(sample.shape)}, the UNet expects (B, {self.horizon}, "
                f"{self.in_channels})"
            )
        if past.shape[1:] != (self.past_steps, self.state_dim) or past.shape[0] != b:
            raise ShapeError(
                f"past has shape {tuple(past.shape)}, the UNet expects ({b}, {self.past_steps}, "
                f"{self.state_dim})"
            )
        if condition is None:
            if not isinstance(timestep, Tensor) or timestep.ndim == 0:
                timestep = torch.full((b,), int(timestep), device=sample.device, dtype=torch.long)
            condition = self.block_conditions(
                self.embed_condition(timestep, past, latent, keep_cond)
            )
        elif len(condition) != len(self._conditioned_blocks()):
            raise ShapeError(
                f"condition has {len(condition)} entries, the UNet has "
                f"{len(self._conditioned_blocks())} conditioned blocks (see block_conditions)"
            )
        conds = iter(condition)

        def take(n: int) -> list[Tensor]:
            return [next(conds) for _ in range(n)]

        # (B, C, 1, T) channels-last from here to the output: the (B, T, C) memory itself
        x = _rows(sample)
        skips = []
        for stage, down in zip(self.down, self.downsample, strict=True):
            x = stage(x, take(self.blocks_per_level))
            skips.append(x)
            x = down(x)
        x = self.mid(x, next(conds))
        if len(self.attention):
            tokens = _sequence(x) + typing.cast(Tensor, self.positions).to(x.dtype).transpose(1, 2)
            for attn in self.attention:
                tokens = attn(tokens, next(conds))
            x = _rows(tokens)
        skips.pop()  # the deepest level's skip is the mid block's own input
        for stage, up in zip(self.up, self.upsample, strict=True):
            x = stage(torch.cat([up(x), skips.pop()], dim=1), take(self.blocks_per_level))
        skip = sample
        if self.input_skip is not None:
            if isinstance(timestep, Tensor) and timestep.ndim:
                scale = self.input_skip[timestep.to(self.input_skip.device)]
                skip = sample * scale.to(sample.dtype)[:, None, None]
            else:
                skip = sample * self.input_skip[int(timestep)].to(sample.dtype)
        h = torch.cat([self.head(x), _rows(skip)], dim=1)
        out = _sequence(self.out(h))
        if self.projection is not None:
            out = torch.einsum("ts,bsc->btc", self.projection.to(out.dtype), out)
        return out
