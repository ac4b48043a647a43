"""The panorama VAE: a (5, 180, 360) uint8 visual memory to a latent_dim vector and back.

Input channels: R, G, B, D scaled to [0, 1] (continuous) and the class channel as 8 one-hot
channels (dropped by the RGBD-only ablation). Every convolution pads circularly along the
azimuth (columns: 0 and 359 are neighbours, behind the wearer) and with zeros along the
elevation. The encoder is a stack of strided conv stages then a linear map to the posterior's
mean and log-variance; the decoder mirrors it with nearest-neighbour up-sampling.

The loss is InfoVAE's (Zhao et al. 2019): the MMD between the batch's latents and samples of
the N(0, I) prior (inverse multiquadric or RBF kernels at several scales), plus L1 on R, G, B,
D, cross-entropy on the classes, and a down-weighted KL that keeps the posterior's variance
finite; the weights come from `VAEConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .config import NUM_CLASSES, PANORAMA_SHAPE, ModelConfig
from .errors import ShapeError

__all__ = ["PanoramaVAE", "VAELoss", "mmd", "panorama_to_input"]

_MMD_SCALES = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)
_EMPTY_CLASS = NUM_CLASSES - 1  # `other` (SPEC §3.3)


def panorama_to_input(panorama: Tensor, use_semantics: bool = True) -> Tensor:
    """(B, 5, 180, 360) uint8 -> (B, 4 [+ 8], 180, 360) float: RGBD in [0, 1], one-hot classes
    (ids above 7 count as `other`)."""
    if panorama.ndim != 4 or tuple(panorama.shape[1:]) != PANORAMA_SHAPE:
        raise ShapeError(
            f"panorama has shape {tuple(panorama.shape)}, expected (B, {PANORAMA_SHAPE[0]}, "
            f"{PANORAMA_SHAPE[1]}, {PANORAMA_SHAPE[2]}) uint8"
        )
    if panorama.dtype != torch.uint8:
        raise ShapeError(f"panorama must be uint8 (SPEC §3.4), got {panorama.dtype}")
    rgbd = panorama[:, :4].float() / 255.0
    if not use_semantics:
        return rgbd
    classes = panorama[:, 4].long().clamp(max=_EMPTY_CLASS)
    onehot = nn.functional.one_hot(classes, NUM_CLASSES).permute(0, 3, 1, 2).float()
    return torch.cat([rgbd, onehot], dim=1)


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
    then GroupNorm and Mish (none of those for the output head)."""

    def __init__(
        self, c_in: int, c_out: int, kernel: int, stride: int = 1, groups: int | None = 8
    ) -> None:
        super().__init__()
        self.pad = kernel // 2
        self.conv = nn.Conv2d(c_in, c_out, kernel, stride=stride, padding=(self.pad, 0))
        self.post: nn.Module = (
            nn.Sequential(nn.GroupNorm(groups, c_out), nn.Mish()) if groups else nn.Identity()
        )

    def forward(self, x: Tensor) -> Tensor:
        """x: (B, C_in, H, W) -> (B, C_out, H / stride, W / stride)."""
        p = self.pad
        if p:  # wrap the azimuth; the conv itself zero-pads the elevation
            x = torch.cat([x[..., -p:], x, x[..., :p]], dim=-1)
        return self.post(self.conv(x))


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
        widths, strides, k, g = vc.widths, vc.strides, vc.kernel_size, vc.groups
        chans = [c_in, *widths]
        self.encoder = nn.Sequential(
            *(_CircularConv(chans[i], chans[i + 1], k, strides[i], g) for i in range(len(widths)))
        )
        factor = 1
        for s in strides:
            factor *= s
        self.grid = (PANORAMA_SHAPE[1] // factor, PANORAMA_SHAPE[2] // factor)
        flat = widths[-1] * self.grid[0] * self.grid[1]
        self.to_posterior = nn.Linear(flat, 2 * config.latent_dim)
        self.from_latent = nn.Linear(config.latent_dim, flat)
        layers: list[nn.Module] = []
        for i in reversed(range(1, len(widths))):
            layers += [
                nn.Upsample(scale_factor=strides[i], mode="nearest"),
                _CircularConv(widths[i], widths[i - 1], k, 1, g),
            ]
        layers.append(nn.Upsample(scale_factor=strides[0], mode="nearest"))
        self.decoder = nn.Sequential(*layers)
        self.head = _CircularConv(widths[0], c_in, k, 1, None)

    def posterior(self, panorama: Tensor) -> tuple[Tensor, Tensor]:
        """(B, 5, 180, 360) uint8 -> mean and log-variance, each (B, latent_dim)."""
        x = panorama_to_input(panorama, self.use_semantics)
        h = self.encoder(x).flatten(1)
        mu, logvar = self.to_posterior(h).chunk(2, dim=1)
        return mu, logvar.clamp(-30.0, 20.0)

    def encode(self, panorama: Tensor) -> Tensor:
        """(B, 5, 180, 360) uint8 -> the posterior mean (B, latent_dim), deterministic (the
        latent that is cached and conditions the diffusion model)."""
        return self.posterior(panorama)[0]

    def decode_logits(self, z: Tensor) -> tuple[Tensor, Tensor | None]:
        """(B, L) -> RGBD in [0, 1] (B, 4, 180, 360) and class logits (B, 8, 180, 360) (None
        for the RGBD-only VAE)."""
        h = self.from_latent(z).view(z.shape[0], -1, *self.grid)
        out = self.head(self.decoder(h))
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
        z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()
        rgbd, logits = self.decode_logits(z)
        return rgbd, logits, mu, logvar, z

    def loss(self, panorama: Tensor) -> VAELoss:
        """InfoVAE loss of a batch (B >= 2) of (B, 5, 180, 360) uint8 panoramas."""
        vc = self.config.vae
        rgbd, logits, mu, logvar, z = self(panorama)
        target = panorama_to_input(panorama, use_semantics=False)
        l1 = (rgbd - target).abs().mean()
        if logits is not None:
            classes = panorama[:, 4].long().clamp(max=_EMPTY_CLASS)
            ce = nn.functional.cross_entropy(logits, classes)
        else:
            ce = torch.zeros((), device=rgbd.device)
        prior = torch.randn_like(z)
        m = mmd(z, prior, vc.mmd_kernel)
        kl = 0.5 * (mu.square() + logvar.exp() - 1.0 - logvar).mean()
        total = vc.l1_weight * l1 + vc.ce_weight * ce + vc.mmd_weight * m + vc.kl_weight * kl
        parts = torch.stack([l1, ce, m, kl]).detach().tolist()
        return VAELoss(total, *parts)
