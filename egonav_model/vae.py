"""The panorama VAE: a (5, 180, 360) uint8 visual memory to a latent_dim vector and back.

Input channels: R, G, B, D scaled to [0, 1] (continuous) and the class channel as 8 one-hot
channels (dropped by the RGBD-only ablation). Every convolution pads circularly along the
azimuth (columns: 0 and 359 are neighbours, behind the wearer) and with zeros along the
elevation. The encoder is a stack of strided conv stages then a linear map to the posterior's
mean and log-variance; the decoder mirrors it with nearest-neighbour up-sampling.

With `vae.patchify` the first stage is a patch embedding (a p x p convolution of stride p,
p = strides[0]: its patches never straddle the seam, so it needs no padding) and the decoder's
head its mirror (a 1 x 1 convolution to p^2 values of each channel, one a pixel of the patch);
no convolution runs at full resolution. Both run as one matrix product over the panoramas'
pixels laid out in patch order (`_pixels`): each channel one contiguous plane, with the
one-hot input, the reconstruction loss and its targets in that same order, so that nothing at
full resolution is shuffled between layouts.

The loss is InfoVAE's (Zhao et al. 2019): the MMD between the batch's latents and samples of
the N(0, I) prior (inverse multiquadric or RBF kernels at several scales), plus L1 on R, G, B,
D, cross-entropy on the classes, and a down-weighted KL that keeps the posterior's variance
finite; the weights come from `VAEConfig`.
"""

from __future__ import annotations

import typing
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .config import NUM_CLASSES, PANORAMA_SHAPE, ModelConfig
from .diffusion import autocast
from .errors import ShapeError
from .unet1d import activation

__all__ = ["PanoramaVAE", "VAELoss", "mmd", "panorama_to_input"]

_MMD_SCALES = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)
_EMPTY_CLASS = NUM_CLASSES - 1  # `other` (SPEC §3.3)


def _check_panorama(panorama: Tensor) -> None:
    if panorama.ndim != 4 or tuple(panorama.shape[1:]) != PANORAMA_SHAPE:
        raise ShapeError(
            f"panorama has shape {tuple(panorama.shape)}, expected (B, {PANORAMA_SHAPE[0]}, "
            f"{PANORAMA_SHAPE[1]}, {PANORAMA_SHAPE[2]}) uint8"
        )
    if panorama.dtype != torch.uint8:
        raise ShapeError(
            f"panorama must be uint8 (5, 180, 360) as the dataset stores it (docs/vm.md), got "
            f"{panorama.dtype}"
        )


def _fill_input(out: Tensor, pixels: Tensor, use_semantics: bool, dim: int) -> Tensor:
    """Write RGBD / 255 and the one-hot classes of the uint8 `pixels` (5 channels along `dim`)
    into `out` (4 [+ 8] channels along `dim`): one pass each, no temporaries."""
    torch.div(pixels.narrow(dim, 0, 4), 255.0, out=out.narrow(dim, 0, 4))
    if use_semantics:  # zeros, then a one at each pixel's class
        classes = pixels.narrow(dim, 4, 1).long().clamp_(max=_EMPTY_CLASS)
        out.narrow(dim, 4, NUM_CLASSES).zero_().scatter_(dim, classes, 1.0)
    return out


def panorama_to_input(panorama: Tensor, use_semantics: bool = True) -> Tensor:
    """(B, 5, 180, 360) uint8 -> (B, 4 [+ 8], 180, 360) float: RGBD in [0, 1], one-hot classes
    (ids above 7 count as `other`)."""
    _check_panorama(panorama)
    b, _, h, w = panorama.shape
    c = 4 + (NUM_CLASSES if use_semantics else 0)
    out = torch.empty((b, c, h, w), device=panorama.device)
    return _fill_input(out, panorama, use_semantics, dim=1)


def mmd(z: Tensor, prior: Tensor, kernel: str = "imq") -> Tensor:
    """Squared MMD between samples z (N, L) and prior (M, L), a sum of kernels at several
    scales C = 2 L s, averaged (WAE, Tolstikhin et al. 2018): imq C / (C + |x - y|^2), rbf
    exp(-|x - y|^2 / C).

    The biased (V-statistic) estimate: never negative, so that with the small batches of a
    VAE the optimiser cannot drive the loss below zero by spreading the latents apart (the
    unbiased estimate can, and does)."""
    n, m, dim = z.shape[0], prior.shape[0], z.shape[1]
    if n < 2 or m < 2:
        raise ShapeError(f"the MMD needs at least 2 samples on each side, got {n} and {m}")

    def k(a: Tensor, b: Tensor) -> Tensor:
        d2 = torch.cdist(a, b).square()
        out = torch.zeros_like(d2)
        for s in _MMD_SCALES:
            c = 2.0 * dim * s
            out = out + (c / (c + d2) if kernel == "imq" else torch.exp(-d2 / c))
        return out / len(_MMD_SCALES)

    return k(z, z).mean() + k(prior, prior).mean() - 2 * k(z, prior).mean()


class _CircularConv(nn.Module):
    """Conv2d padded circularly along the width (azimuth) and with zeros along the height,
    then GroupNorm and an activation (`mish` or `silu`; neither for the output head). `pad`
    defaults to kernel // 2; a patch embedding (kernel = stride) needs none: its patches never
    straddle the seam."""

    def __init__(
        self,
        c_in: int,
        c_out: int,
        kernel: int,
        stride: int = 1,
        groups: int | None = 8,
        pad: int | None = None,
        act: str = "mish",
    ) -> None:
        super().__init__()
        self.pad = kernel // 2 if pad is None else pad
        self.conv = nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=(self.pad, 0))
        self.post: nn.Module = (
            nn.Sequential(nn.GroupNorm(groups, c_out), activation(act)) if groups else nn.Identity()
        )

    def forward(self, x: Tensor) -> Tensor:
        """x: (B, C_in, H, W) -> (B, C_out, H / stride, W / stride)."""
        p = self.pad
        if p:  # wrap the azimuth; the conv itself zero-pads the elevation
            x = torch.cat([x[..., -p:], x, x[..., :p]], dim=-1)
        return self.post(self.conv(x))


def _matrix(conv: nn.Conv2d) -> tuple[Tensor, Tensor]:
    """A convolution's weight as a matrix (out, in x kernel), its bias as a column (out, 1)."""
    assert conv.bias is not None
    return conv.weight.view(conv.out_channels, -1), conv.bias[:, None]


@dataclass(frozen=True)
class VAELoss:
    """The weighted total and its parts (unweighted), floats for logging except `total`."""

    total: Tensor
    l1: float
    ce: float
    mmd: float
    kl: float


class PanoramaVAE(nn.Module):
    """(B, 5, 180, 360) uint8 panoramas <-> (B, latent_dim) latents."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        vc = config.vae
        self.config = config
        self.use_semantics = config.use_semantics
        self.latent_dim = config.latent_dim
        c_in = config.panorama_channels
        widths, strides, k, g, act = vc.widths, vc.strides, vc.kernel_size, vc.groups, vc.activation
        chans = [c_in, *widths]
        stages = [
            _CircularConv(chans[i], chans[i + 1], k, strides[i], g, act=act)
            for i in range(len(widths))
        ]
        self.patch = strides[0] if vc.patchify else 0
        """The patch side of a patchifying VAE (0: none)."""
        if self.patch:  # non-overlapping strides[0] x strides[0] patches
            stages[0] = _CircularConv(c_in, widths[0], self.patch, self.patch, g, 0, act)
        self.encoder = nn.Sequential(*stages)
        factor = 1
        for s in strides:
            factor *= s
        self.grid = (PANORAMA_SHAPE[1] // factor, PANORAMA_SHAPE[2] // factor)
        self.patch_grid = (PANORAMA_SHAPE[1] // strides[0], PANORAMA_SHAPE[2] // strides[0])
        flat = widths[-1] * self.grid[0] * self.grid[1]
        self.to_posterior = nn.Linear(flat, 2 * config.latent_dim)
        self.from_latent = nn.Linear(config.latent_dim, flat)
        layers: list[nn.Module] = []
        for i in reversed(range(1, len(widths))):
            layers += [
                nn.Upsample(scale_factor=strides[i], mode="nearest"),
                _CircularConv(widths[i], widths[i - 1], k, 1, g, act=act),
            ]
        if not self.patch:
            layers.append(nn.Upsample(scale_factor=strides[0], mode="nearest"))
        self.decoder = nn.Sequential(*layers)
        if self.patch:
            # each feature -> its patch: output channel c p^2 + i p + j is channel c of the
            # patch's pixel (i, j), as a pixel shuffle has them (run as a product: `_decode`)
            self.head = _CircularConv(widths[0], c_in * self.patch**2, 1, 1, None)
        else:
            self.head = _CircularConv(widths[0], c_in, k, 1, None)
        self.channels = c_in

    # --- patch order ----------------------------------------------------------------------
    # With patches, the pixels of a batch are laid out channel by channel, then by their place
    # (i, j) in their patch, then by patch (panorama, row, column): (C, p^2, N), N = B H W / p^2.
    # The patch embedding and the head are then single matrix products over N, and the loss
    # compares channel planes of the same layout.

    def _pixels(self, panorama: Tensor) -> Tensor:
        """(B, 5, H, W) uint8 -> (5, p^2, N) uint8 in patch order (a cheap byte copy)."""
        b, c, h, w = panorama.shape
        p = self.patch
        grid = panorama.reshape(b, c, h // p, p, w // p, p).permute(1, 3, 5, 0, 2, 4)
        return grid.reshape(c, p * p, -1)

    def _patch_input(self, pixels: Tensor) -> Tensor:
        """(5, p^2, N) uint8 -> the network's input channels (C, p^2, N) float, same order."""
        out = torch.empty((self.channels, *pixels.shape[1:]), device=pixels.device)
        return _fill_input(out, pixels, self.use_semantics, dim=0)

    def _embed_patches(self, x: Tensor, b: int) -> Tensor:
        """(C, p^2, N) -> the first stage's output (B, widths[0], H / p, W / p): its p x p
        convolution of stride p as one product (the weight's (c, i, j) are x's rows)."""
        first = typing.cast(_CircularConv, self.encoder[0])
        w, bias = _matrix(first.conv)
        h = torch.addmm(bias, w, x.view(w.shape[1], -1))
        h = h.view(-1, b, *self.patch_grid).transpose(0, 1).contiguous()
        out: Tensor = first.post(h)
        return out

    # --- encoder ----------------------------------------------------------------------------

    def _input(self, panorama: Tensor) -> tuple[Tensor, Tensor | None]:
        """The network input of checked panoramas: (B, C, H, W), or with patches (C, p^2, N)
        and the (5, p^2, N) uint8 pixels it came from."""
        _check_panorama(panorama)
        if not self.patch:
            return panorama_to_input(panorama, self.use_semantics), None
        pixels = self._pixels(panorama)
        return self._patch_input(pixels), pixels

    def _posterior(self, x: Tensor, b: int) -> tuple[Tensor, Tensor]:
        """The network input of `_input` (b panoramas) -> mean and log-variance."""
        h = self.encoder[1:](self._embed_patches(x, b)) if self.patch else self.encoder(x)
        mu, logvar = self.to_posterior(h.flatten(1)).chunk(2, dim=1)
        return mu, logvar.clamp(-30.0, 20.0)

    def posterior(self, panorama: Tensor) -> tuple[Tensor, Tensor]:
        """(B, 5, 180, 360) uint8 -> mean and log-variance, each (B, latent_dim)."""
        return self._posterior(self._input(panorama)[0], panorama.shape[0])

    def encode(self, panorama: Tensor) -> Tensor:
        """(B, 5, 180, 360) uint8 -> the posterior mean (B, latent_dim), deterministic (the
        latent that is cached and conditions the diffusion model)."""
        return self.posterior(panorama)[0]

    # --- decoder ----------------------------------------------------------------------------

    def _decode(self, z: Tensor) -> Tensor:
        """(B, L) -> the head's output: (B, C, 180, 360), or with patches (C, p^2, N) in
        patch order."""
        h = self.decoder(self.from_latent(z).view(z.shape[0], -1, *self.grid))
        if not self.patch:
            out: Tensor = self.head(h)
            return out
        w, bias = _matrix(self.head.conv)
        flat = h.transpose(0, 1).reshape(w.shape[1], -1)  # (widths[0], N)
        return torch.addmm(bias, w, flat).view(self.channels, self.patch**2, -1)

    def decode_logits(self, z: Tensor) -> tuple[Tensor, Tensor | None]:
        """(B, L) -> RGBD in [0, 1] (B, 4, 180, 360) and class logits (B, 8, 180, 360) (None
        for the RGBD-only VAE)."""
        out = self._decode(z)
        if self.patch:  # (C, p, p, B, H/p, W/p) -> (B, C, H/p, p, W/p, p) = (B, C, H, W)
            p, (gh, gw) = self.patch, self.patch_grid
            out = out.view(self.channels, p, p, -1, gh, gw).permute(3, 0, 4, 1, 5, 2)
            out = out.reshape(z.shape[0], self.channels, gh * p, gw * p)
        rgbd = torch.sigmoid(out[:, :4])
        return rgbd, (out[:, 4:] if self.use_semantics else None)

    @torch.inference_mode()
    def decode(self, z: Tensor) -> Tensor:
        """(B, L) latents -> (B, 5, 180, 360) uint8 panoramas: RGBD rounded, class = argmax
        (`other`, 7, everywhere for the RGBD-only VAE)."""
        rgbd, logits = self.decode_logits(z)
        rgbd_u8 = (rgbd * 255.0).round().to(torch.uint8)
        if logits is None:
            cls = torch.full_like(rgbd_u8[:, :1], _EMPTY_CLASS)
        else:
            cls = logits.argmax(dim=1, keepdim=True).to(torch.uint8)
        return torch.cat([rgbd_u8, cls], dim=1)

    def forward(self, panorama: Tensor) -> tuple[Tensor, Tensor | None, Tensor, Tensor, Tensor]:
        """(B, 5, 180, 360) uint8 -> rgbd (B, 4, H, W), logits (B, 8, H, W) or None, mu,
        logvar and the sampled z (B, L)."""
        mu, logvar = self.posterior(panorama)
        z = self._sample(mu, logvar)
        rgbd, logits = self.decode_logits(z)
        return rgbd, logits, mu, logvar, z

    @staticmethod
    def _sample(mu: Tensor, logvar: Tensor) -> Tensor:
        return mu + torch.randn_like(mu) * (0.5 * logvar).exp()

    def loss(
        self,
        panorama: Tensor,
        noise: Tensor | None = None,
        prior: Tensor | None = None,
        gather: Callable[[Tensor], Tensor] | None = None,
    ) -> VAELoss:
        """InfoVAE loss of a batch (B >= 2) of (B, 5, 180, 360) uint8 panoramas.

        `noise` (B, L): the reparameterisation's standard normal draws (None: drawn here);
        `prior` (M, L): the prior's samples for the MMD (None: drawn here, as many as z);
        `gather`: takes this process's z (B, L) to the whole batch's (all ranks', with the
        gradient of each rank's own part), so that under DDP the MMD is the whole batch's,
        as in one process (the other terms are means over the batch, which DDP's average
        of the ranks' gradients makes the whole batch's).

        With patches the reconstruction terms are taken in patch order, the head's output
        against the input's own channels: the same means over the same pixels, with nothing at
        full resolution put into image order (or its gradient back)."""
        vc = self.config.vae
        x, pixels = self._input(panorama)
        # the networks in bf16 on CUDA (train.mixed_precision), the loss terms in float32
        with autocast(panorama.device, self.config.train.mixed_precision):
            mu, logvar = self._posterior(x, panorama.shape[0])
            if noise is None:
                z = self._sample(mu, logvar)
            else:
                z = mu + noise.to(mu.dtype) * (0.5 * logvar).exp()
            out = self._decode(z)
        mu, logvar, z, out = mu.float(), logvar.float(), z.float(), out.float()
        if pixels is not None:  # channel planes (1, C, M), M = every pixel in patch order
            out, x = out.view(1, self.channels, -1), x.view(1, self.channels, -1)
            classes = pixels[4].view(1, -1)
        else:
            classes = panorama[:, 4]
        # split, not slices: its backward is one concatenation, not a zero-filled full-size
        # gradient per slice
        rgbd_l, *logits = out.split([4, NUM_CLASSES] if self.use_semantics else [4], dim=1)
        l1 = (torch.sigmoid(rgbd_l) - x[:, :4]).abs().mean()
        if logits:
            ce = nn.functional.cross_entropy(logits[0], classes.long().clamp(max=_EMPTY_CLASS))
        else:
            ce = torch.zeros((), device=out.device)
        z_all = z if gather is None else gather(z)
        if prior is None:
            prior = torch.randn_like(z_all)
        m = mmd(z_all, prior.to(z_all.dtype), vc.mmd_kernel)
        kl = 0.5 * (mu.square() + logvar.exp() - 1.0 - logvar).mean()
        total = vc.l1_weight * l1 + vc.ce_weight * ce + vc.mmd_weight * m + vc.kl_weight * kl
        values = torch.stack([l1, ce, m, kl]).detach().tolist()
        return VAELoss(total, *values)
