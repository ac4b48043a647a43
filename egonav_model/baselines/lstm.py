"""The LSTM-VAE baseline (the paper's "VAE-LSTM", BASELINES.md): a recurrent model that
predicts the future states auto-regressively from the past states and the panorama's VAE
latent. The trajectory part is deterministic; the only randomness is in the visual encoding.

As built (the faithful reading of BASELINES.md):

- an `nn.LSTM` encoder (`lstm.layers` layers, `lstm.hidden` wide) over the P past states; its
  top layer's final hidden state h_P is the past encoding;
- an `nn.LSTMCell` of the same width decodes the F future steps one at a time. Step k is fed
  [previous state, h_P, latent] (the first step's previous state is past[-1], the current
  state) and starts from the encoder's final (h, c) of the top layer. The loop steps the
  cell's weights by hand, exactly as `nn.LSTMCell`, so that the projection of the constant
  [h_P, latent] is computed once a rollout, not once a step;
- a linear head predicts each step's change of state: s_k = s_{k-1} + head(h_k), so an
  untrained model stays near the current state and the deltas it learns are small numbers in
  normalised units (an absolute head must reproduce the whole state at every step);
- Smooth L1 on the F predicted states (all 9 channels, normalised units);
- scheduled sampling (Bengio et al. 2015): in training, step k > 0 is fed the true state
  s_{k-1} instead of its own prediction with probability `lstm.teacher_forcing * (1 -
  progress)`, decaying linearly to free running at the end of training. The loss gradient
  flows through the fed-back predictions;
- several futures of one window come from latents drawn from the VAE posterior, latent +
  latent_std * eps (`lstm.latent_samples`); without `latent_std`, or with `latent_samples =
  false`, every sample is the one deterministic future.

All windows and all their samples go through the step loop as one batch.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from ..config import ModelConfig
from ..diffusion import randn
from ..errors import ShapeError
from ._common import DIRECT, check_inputs, check_progress, check_request, check_target

__all__ = ["LSTMVAE"]

HEAD_INIT_SCALE = 0.1
"""The delta head's initial weights are scaled down by this: a fresh model's 100-step rollout
stays near the current state instead of drifting by a random step each step."""


class LSTMVAE(nn.Module):
    """LSTM encoder over the past, LSTM cell decoder over the future (the `lstm` variant)."""

    samplers: tuple[str, ...] = (DIRECT,)
    trainable = True

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        c, s = config.lstm, config.state_dim
        self.latent_dim = config.latent_dim if config.use_panorama else 0
        self.stochastic = c.latent_samples and config.use_panorama
        self.encoder = nn.LSTM(s, c.hidden, num_layers=c.layers, batch_first=True)
        self.cell = nn.LSTMCell(s + c.hidden + self.latent_dim, c.hidden)
        self.head = nn.Linear(c.hidden, s)
        with torch.no_grad():
            self.head.weight.mul_(HEAD_INIT_SCALE)
            self.head.bias.zero_()

    @property
    def device(self) -> torch.device:
        return self.head.weight.device

    # --- the network --------------------------------------------------------------------------

    def encode(self, past: Tensor) -> tuple[Tensor, Tensor]:
        """past (N, P, S) -> the top layer's final hidden and cell states, (N, H) each (the
        hidden state is the past encoding)."""
        _, (h, c) = self.encoder(past)
        return h[-1], c[-1]

    def decode(
        self,
        past: Tensor,
        encoding: tuple[Tensor, Tensor],
        latent: Tensor | None,
        target: Tensor | None = None,
        teacher: Tensor | None = None,
    ) -> Tensor:
        """Roll the decoder out over the F future steps.

        past (N, P, S) (its last state starts the rollout), encoding: `encode`'s (N, H) pair,
        latent (N, L) or None; target (N, F, S) and teacher (N, F) bool: the steps fed the
        true previous state (scheduled sampling; teacher[:, 0] is unused, the first step is
        fed past[-1] either way) -> the predicted states (N, F, S).
        """
        h, c = encoding
        context = h if latent is None else torch.cat([h, latent], dim=-1)  # (N, H + L)
        # The cell's input is [state, context]: its projection of the constant context (and
        # the biases) is computed once, leaving two small products a step.
        s, cell = self.config.state_dim, self.cell
        w_state, w_context = cell.weight_ih[:, :s].t(), cell.weight_ih[:, s:]
        fixed = nn.functional.linear(context, w_context, cell.bias_ih + cell.bias_hh)
        w_hidden = cell.weight_hh.t()
        state = past[:, -1]
        out = []
        for k in range(self.config.future_steps):
            if teacher is not None and target is not None and k > 0:
                state = torch.where(teacher[:, k, None], target[:, k - 1], state)
            gates = torch.addmm(torch.addmm(fixed, state, w_state), h, w_hidden)
            i, f, g, o = gates.chunk(4, dim=1)  # nn.LSTMCell's gate order
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            h = torch.sigmoid(o) * torch.tanh(c)
            state = state + self.head(h)
            out.append(state)
        return torch.stack(out, dim=1)

    def forward(self, past: Tensor, latent: Tensor | None = None) -> Tensor:
        """past (B, P, S), latent (B, L) or None -> the deterministic future (B, F, S)."""
        return self.decode(past, self.encode(past), self._latent(latent))

    # --- training -----------------------------------------------------------------------------

    def draw(
        self,
        batch: int,
        generator: torch.Generator | None,
        device: torch.device,
        progress: float = 1.0,
    ) -> tuple[Tensor]:
        """The scheduled-sampling mask (B, F) bool: True where a decoder step is fed the true
        previous state, each with probability teacher_forcing * (1 - progress)."""
        share = self.config.lstm.teacher_forcing * (1.0 - check_progress(progress))
        gen_device = generator.device if generator is not None else device
        shape = (batch, self.config.future_steps)
        u = torch.rand(shape, generator=generator, device=gen_device)
        return ((u < share).to(device),)

    def loss(
        self,
        target: Tensor,
        past: Tensor,
        latent: Tensor | None = None,
        generator: torch.Generator | None = None,
        draws: tuple[Tensor, ...] | None = None,
    ) -> Tensor:
        """Smooth L1 between the true and the predicted future states ().

        target (B, F, S), past (B, P, S), latent (B, L) (the posterior mean) or None; draws:
        `draw`'s mask, drawn here from `generator` at progress 1 (no teacher forcing, the
        rollout of inference) when None.
        """
        check_inputs(self.config, past, latent)
        check_target(self.config, target, past)
        (teacher,) = draws or self.draw(past.shape[0], generator, past.device)
        if teacher.shape != target.shape[:2]:
            raise ShapeError(
                f"the teacher-forcing mask has shape {tuple(teacher.shape)}, the batch needs "
                f"{tuple(target.shape[:2])}; make draws with this model's draw()"
            )
        pred = self.decode(past, self.encode(past), self._latent(latent), target, teacher)
        return nn.functional.smooth_l1_loss(pred, target)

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
        """(B, n_samples, F, S) normalised futures of past (B, P, S) and latent (B, L).

        With `lstm.latent_samples` and `latent_std` (B, L), the posterior's standard deviation
        in normalised units, sample k decodes latent + latent_std * eps_k, eps_k drawn from
        `generator`; otherwise every sample is the deterministic future of the latent.
        """
        check_request("LSTM-VAE", self.samplers, sampler, n_samples, options)
        check_inputs(self.config, past, latent)
        dev = self.device
        past = past.to(dev)
        z = self._latent(latent)
        b, n = past.shape[0], n_samples
        if not (self.stochastic and latent_std is not None and z is not None):
            return self(past, z)[:, None].expand(-1, n, -1, -1).contiguous()
        if latent_std.shape != z.shape:
            raise ShapeError(
                f"latent_std has shape {tuple(latent_std.shape)}, the model expects "
                f"{tuple(z.shape)} (one standard deviation a latent channel)"
            )
        eps = randn((b, n, self.latent_dim), generator, dev)
        z_n = (z[:, None] + latent_std.to(dev)[:, None] * eps).reshape(b * n, -1)
        h, c = self.encode(past)  # once a window, then shared by its samples
        enc = (h.repeat_interleave(n, dim=0), c.repeat_interleave(n, dim=0))
        future = self.decode(past.repeat_interleave(n, dim=0), enc, z_n)
        return future.view(b, n, *future.shape[1:])

    def _latent(self, latent: Tensor | None) -> Tensor | None:
        """The latent the model uses: None for a model without the panorama."""
        return latent.to(self.device) if latent is not None and self.latent_dim else None
