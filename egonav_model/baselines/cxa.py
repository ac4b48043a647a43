"""The cascaded cross-attention transformer of Qiu et al., RA-L 2022 (BASELINES.md), with the
one cascade stage EgoNav's inputs allow (no tracked people).

As built:

- tokens: the past states sub-sampled every `cxa.token_stride` steps, ending at the current
  state (steps s-1, 2s-1, ..., P-1: 100 past steps -> 10 pose tokens), and as many scene
  tokens, each the current panorama's latent (the only one a window has): the repeated latent
  keeps the original's one token a time step for each modality, and a window with a latent for
  every past step would only change `_scene_tokens`;
- one pre-LayerNorm transformer encoder a modality, separate weights: linear embedding,
  sinusoidal positional encoding, dropout, `cxa.encoder_layers` layers, a final LayerNorm;
- cascaded cross-attention, one stage: F <- MHA(query = LayerNorm(F), key = value = E) + F
  with F the pose encoding and E the scene encoding (only the query normalised, no
  feed-forward); the result is the decoder's memory (the pose encoding alone without the
  panorama);
- a pre-LayerNorm transformer decoder (causal self-attention, cross-attention to the memory)
  decoding F / stride future tokens greedily, auto-regressively, in training as in inference
  (no teacher forcing, as the authors). The first input token is the current state past[-1];
  each output goes through a linear head to the change of state, added to its input token's
  state (so an untrained model stays near the current state), and is fed back as the next input;
  each token runs through the decoder once, its layers keeping the keys of the tokens before;
- token j is future step (j + 1) * stride; every step between is interpolated linearly per
  channel (position and ortho6d alike) between its two neighbouring tokens, step 0 being the
  current state past[-1];
- L2 loss on all F interpolated steps.

Deterministic: its samples of one window are one future repeated. Dropout is on in training
mode only: call `.eval()` before sampling.
"""

from __future__ import annotations

import math
import typing
from typing import Any

import torch
from torch import Tensor, nn

from ..config import CXAConfig, ModelConfig
from ._common import DIRECT, check_inputs, check_request, check_target

__all__ = ["CXATransformer", "interpolation_matrix", "sinusoidal_encoding"]

HEAD_INIT_SCALE = 0.1
"""The delta head's initial weights are scaled down by this: a fresh model's rollout stays near
the current state."""


def sinusoidal_encoding(length: int, d_model: int) -> Tensor:
    """The positional encoding of Vaswani et al. 2017, (length, d_model) float32."""
    position = torch.arange(length, dtype=torch.float32)[:, None]
    freq = torch.exp(torch.arange(0, d_model, 2, dtype=torch.float32) * (-math.log(1e4) / d_model))
    pe = torch.zeros(length, d_model)
    pe[:, 0::2] = torch.sin(position * freq)
    pe[:, 1::2] = torch.cos(position * freq)[:, : d_model // 2]
    return pe


def interpolation_matrix(future_steps: int, stride: int) -> Tensor:
    """(F, F / stride + 1) weights W with future = W @ [current state, token 1 .. token T]:
    step i (1-based) lies between anchors i // stride and i // stride + 1, linearly."""
    tokens = future_steps // stride
    w = torch.zeros(future_steps, tokens + 1)
    for i in range(1, future_steps + 1):
        anchor, rest = divmod(i, stride)
        w[i - 1, anchor] = 1.0 - rest / stride
        if rest:
            w[i - 1, anchor + 1] = rest / stride
    return w


def _encoder(c: CXAConfig) -> nn.TransformerEncoder:
    layer = nn.TransformerEncoderLayer(
        c.d_model, c.heads, c.ff, c.dropout, batch_first=True, norm_first=True
    )
    return nn.TransformerEncoder(
        layer, c.encoder_layers, norm=nn.LayerNorm(c.d_model), enable_nested_tensor=False
    )


class CXATransformer(nn.Module):
    """Pose and scene encoders, one cascaded cross-attention stage, a greedy auto-regressive
    decoder over sub-sampled future tokens (the `cxa` variant)."""

    samplers: tuple[str, ...] = (DIRECT,)
    trainable = True
    stochastic = False

    positions: Tensor
    interpolation: Tensor

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        c, s = config.cxa, config.state_dim
        self.stride = c.token_stride
        self.past_tokens = config.past_steps // c.token_stride
        self.future_tokens = config.future_steps // c.token_stride
        d = c.d_model
        self.pose_embed = nn.Linear(s, d)
        self.pose_encoder = _encoder(c)
        self.scene_embed: nn.Linear | None = None
        self.scene_encoder: nn.TransformerEncoder | None = None
        self.cross_norm: nn.LayerNorm | None = None
        self.cross: nn.MultiheadAttention | None = None
        if config.use_panorama:
            self.scene_embed = nn.Linear(config.latent_dim, d)
            self.scene_encoder = _encoder(c)
            self.cross_norm = nn.LayerNorm(d)
            self.cross = nn.MultiheadAttention(d, c.heads, dropout=c.dropout, batch_first=True)
        self.token_embed = nn.Linear(s, d)
        layer = nn.TransformerDecoderLayer(
            d, c.heads, c.ff, c.dropout, batch_first=True, norm_first=True
        )
        self.decoder = nn.TransformerDecoder(layer, c.decoder_layers, norm=nn.LayerNorm(d))
        self.head = nn.Linear(d, s)
        self.dropout = nn.Dropout(c.dropout)
        with torch.no_grad():
            self.head.weight.mul_(HEAD_INIT_SCALE)
            self.head.bias.zero_()
        length = max(self.past_tokens, self.future_tokens)
        self.register_buffer("positions", sinusoidal_encoding(length, d), persistent=False)
        interp = interpolation_matrix(config.future_steps, c.token_stride)
        self.register_buffer("interpolation", interp, persistent=False)
        mask = nn.Transformer.generate_square_subsequent_mask(self.future_tokens)
        self.register_buffer("causal", mask, persistent=False)

    causal: Tensor

    @property
    def device(self) -> torch.device:
        return self.head.weight.device

    # --- the network --------------------------------------------------------------------------

    def _embed(self, embed: nn.Linear, x: Tensor) -> Tensor:
        """(N, T, in) -> embedded, position-encoded tokens (N, T, d)."""
        return self.dropout(embed(x) + self.positions[: x.shape[1]])

    def _pose_tokens(self, past: Tensor) -> Tensor:
        """past (N, P, S) -> every stride-th state, ending at the current one (N, P/s, S)."""
        return past[:, self.stride - 1 :: self.stride]

    def _scene_tokens(self, latent: Tensor) -> Tensor:
        """latent (N, L) -> one scene token a pose token (N, P/s, L): the current latent."""
        return latent[:, None].expand(-1, self.past_tokens, -1)

    def encode(self, past: Tensor, latent: Tensor | None) -> Tensor:
        """past (N, P, S), latent (N, L) or None -> the decoder's memory (N, P/s, d)."""
        fused: Tensor = self.pose_encoder(self._embed(self.pose_embed, self._pose_tokens(past)))
        if latent is None or self.scene_encoder is None:
            return fused
        assert self.scene_embed is not None and self.cross is not None
        assert self.cross_norm is not None
        scene = self.scene_encoder(self._embed(self.scene_embed, self._scene_tokens(latent)))
        query = self.cross_norm(fused)
        attended, _ = self.cross(query, scene, scene, need_weights=False)
        return attended + fused  # one cascade stage: F <- MHA(LN(F), E, E) + F

    def next_states(self, tokens: Tensor, memory: Tensor) -> Tensor:
        """tokens (N, T, S) fed states (the first the current state) -> for each position the
        next token's state (N, T, S); causal: output j sees tokens 0 .. j only."""
        t = tokens.shape[1]
        x = self.decoder(
            self._embed(self.token_embed, tokens),
            memory,
            tgt_mask=self.causal[:t, :t],
            tgt_is_causal=True,
        )
        step: Tensor = self.head(x)
        return tokens + step

    def decode(self, current: Tensor, memory: Tensor) -> Tensor:
        """Greedy auto-regressive decoding from current (N, S), the state past[-1] -> the
        future tokens (N, F/s, S), token j at future step (j + 1) * stride.

        Each token goes through the decoder once: every layer keeps the normalised inputs of
        the tokens before (their keys and values), and the new token's self-attention reads
        them. Without dropout this is `next_states` on the whole sequence at each step (the
        decoder is causal: a later token changes nothing before it), at a fifth of the cost
        for 10 tokens; in training each token's dropout is drawn once, as under teacher
        forcing, not again at every later step."""
        layers = typing.cast(list[nn.TransformerDecoderLayer], list(self.decoder.layers))
        seen: list[Tensor | None] = [None] * len(layers)
        token = current[:, None]
        out = []
        for j in range(self.future_tokens):
            x = self.dropout(self.token_embed(token) + self.positions[j : j + 1])
            for i, layer in enumerate(layers):
                h = layer.norm1(x)
                before = seen[i]
                keys = h if before is None else torch.cat([before, h], dim=1)
                seen[i] = keys
                attended = layer.self_attn(h, keys, keys, need_weights=False)[0]
                x = x + layer.dropout1(attended)
                q = layer.norm2(x)
                crossed = layer.multihead_attn(q, memory, memory, need_weights=False)[0]
                x = x + layer.dropout2(crossed)
                ff = layer.linear2(layer.dropout(layer.activation(layer.linear1(layer.norm3(x)))))
                x = x + layer.dropout3(ff)
            assert self.decoder.norm is not None
            token = token + self.head(self.decoder.norm(x))
            out.append(token)
        return torch.cat(out, dim=1)

    def forward(self, past: Tensor, latent: Tensor | None = None) -> Tensor:
        """past (B, P, S), latent (B, L) or None -> the future (B, F, S), every step."""
        z = latent if self.config.use_panorama else None
        current = past[:, -1]
        tokens = self.decode(current, self.encode(past, z))
        anchors = torch.cat([current[:, None], tokens], dim=1)  # (B, F/s + 1, S)
        return torch.einsum("ft,bts->bfs", self.interpolation, anchors)

    # --- training -----------------------------------------------------------------------------

    def draw(
        self,
        batch: int,
        generator: torch.Generator | None,
        device: torch.device,
        progress: float = 1.0,
    ) -> tuple[Tensor, ...]:
        """No random numbers of its own (dropout draws from torch's global generator): ()."""
        return ()

    def loss(
        self,
        target: Tensor,
        past: Tensor,
        latent: Tensor | None = None,
        generator: torch.Generator | None = None,
        draws: tuple[Tensor, ...] | None = None,
    ) -> Tensor:
        """L2 between the true and the predicted future states, every step (); the future is
        decoded greedily, as in inference. target (B, F, S), past (B, P, S), latent (B, L)."""
        check_inputs(self.config, past, latent)
        check_target(self.config, target, past)
        return nn.functional.mse_loss(self(past, latent), target)

    # --- sampling -----------------------------------------------------------------------------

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
        """(B, n_samples, F, S) normalised: the one future of each window, repeated.

        `generator` and `latent_std` are accepted and unused (the model is deterministic).
        """
        check_request("CXA transformer", self.samplers, sampler, n_samples, options)
        check_inputs(self.config, past, latent)
        dev = self.device
        z = latent.to(dev) if latent is not None else None
        future = self(past.to(dev), z)
        return future[:, None].expand(-1, n_samples, -1, -1).contiguous()
