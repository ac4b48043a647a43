"""The panorama VAE: shapes, circular padding along the azimuth, the MMD, and a short
learning check on panoramas the test builds."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import torch

from egonav_model.config import model_config, named_config
from egonav_model.errors import ShapeError
from egonav_model.vae import PanoramaVAE, _CircularConv, mmd, panorama_to_input


@pytest.fixture(autouse=True)
def _one_thread() -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def scenes(n: int = 4) -> torch.Tensor:
    """(n, 5, 180, 360) uint8: sky (`other`, empty depth) above, floor below the horizon
    with depth growing towards it, a wall band ahead at one azimuth, an obstacle elsewhere."""
    out = np.zeros((n, 5, 180, 360), np.uint8)
    rows = np.arange(180)[:, None].repeat(360, 1)
    for i in range(n):
        p = out[i]
        p[3], p[4] = 255, 7
        floor = rows >= 95 + 5 * i
        p[4][floor], p[1][floor] = 0, 120
        p[3][floor] = np.clip(255 * (180 - rows[floor]) / 90, 0, 255).astype(np.uint8)
        c0 = 60 + 70 * i
        p[4, 40:95, c0 : c0 + 60], p[3, 40:95, c0 : c0 + 60], p[0, 40:95, c0 : c0 + 60] = 3, 80, 200
        c1 = (c0 + 170) % 300
        p[4, 70:110, c1 : c1 + 25], p[3, 70:110, c1 : c1 + 25] = 4, 40
    return torch.from_numpy(out)


def test_shapes_and_dtypes() -> None:
    vae = PanoramaVAE(named_config("tiny")).eval()
    x = scenes(2)
    z = vae.encode(x)
    assert z.shape == (2, 64) and z.dtype == torch.float32
    torch.testing.assert_close(vae.encode(x), z)  # the mean: deterministic
    out = vae.decode(z)
    assert out.shape == (2, 5, 180, 360) and out.dtype == torch.uint8 and int(out[:, 4].max()) <= 7
    assert panorama_to_input(x).shape == (2, 12, 180, 360)
    rgbd = PanoramaVAE(model_config("rgbd_only", "tiny")).eval()
    assert rgbd.encoder[0].conv.in_channels == 4
    assert bool((rgbd.decode(rgbd.encode(x))[:, 4] == 7).all())
    with pytest.raises(ShapeError, match="must be uint8"):
        vae.encode(x.float())
    with pytest.raises(ShapeError, match=r"expected \(B, 5, 180, 360\)"):
        vae.encode(x[:, :, :90])


def test_one_hot_input_and_continuous_rgbd() -> None:
    x = scenes(1)
    inp = panorama_to_input(x)
    torch.testing.assert_close(inp[0, 3], x[0, 3].float() / 255)
    assert bool((inp[0, 4:].sum(0) == 1).all())
    assert bool((inp[0, 4 + 3, 50, 70] == 1) & (inp[0, 4 + 7, 0, 0] == 1))


def test_padding_wraps_the_azimuth_but_not_the_elevation() -> None:
    conv = _CircularConv(1, 1, 3, 1, groups=None)
    with torch.no_grad():
        conv.conv.weight.fill_(1.0)
        conv.conv.bias.zero_()
    x = torch.zeros(1, 1, 180, 360)
    x[0, 0, 90, 0] = 1.0  # behind the wearer, on the seam
    x[0, 0, 0, 200] = 1.0  # straight up
    with torch.no_grad():
        y = conv(x)[0, 0]
    assert y.shape == (180, 360)
    assert y[90, 359] == 1 and y[89, 359] == 1 and y[90, 1] == 1  # wraps to column 359
    assert y[179, 200] == 0 and y[1, 200] == 1  # the zenith does not wrap to the nadir
    assert float(y.sum()) == 9 + 6


def test_the_whole_encoder_is_equivariant_to_azimuth_rotation() -> None:
    """Rolling the panorama by the encoder's total stride (36 columns) rolls its feature map
    by exactly one column: only circular padding everywhere gives that."""
    vae = PanoramaVAE(named_config("tiny")).eval()
    x = panorama_to_input(scenes(1))
    with torch.no_grad():
        f = vae.encoder(x)
        g = vae.encoder(torch.roll(x, 36, dims=-1))
    torch.testing.assert_close(g, torch.roll(f, 1, dims=-1), rtol=1e-4, atol=1e-5)
    wrapped = {id(m.conv) for m in vae.modules() if isinstance(m, _CircularConv)}
    convs = [m for m in vae.modules() if isinstance(m, torch.nn.Conv2d)]
    assert convs and all(id(c) in wrapped for c in convs)  # no plain convolution anywhere


@pytest.mark.parametrize("kernel", ["imq", "rbf"])
def test_mmd_is_small_for_the_prior_and_large_for_a_shifted_cloud(kernel: str) -> None:
    g = torch.Generator().manual_seed(0)
    prior = torch.randn(256, 64, generator=g)
    same = torch.randn(256, 64, generator=g)
    shifted = same + 1.0
    assert 0 <= float(mmd(same, prior, kernel)) < 0.2 * float(mmd(shifted, prior, kernel))
    with pytest.raises(ShapeError, match="at least 2 samples"):
        mmd(same[:1], prior, kernel)


def test_the_tiny_vae_learns_to_reconstruct_its_scenes() -> None:
    torch.manual_seed(0)
    cfg = named_config("tiny")
    vae = PanoramaVAE(cfg)
    x = scenes(4)
    majority = float(torch.bincount(x[:, 4].flatten()).max()) / x[:, 4].numel()
    opt = torch.optim.Adam(vae.parameters(), lr=cfg.vae.lr)
    first = vae.loss(x)
    for _ in range(40):
        loss = vae.loss(x)
        opt.zero_grad()
        loss.total.backward()
        opt.step()
    vae.eval()
    out = vae.decode(vae.encode(x))
    accuracy = float((out[:, 4] == x[:, 4]).float().mean())
    assert majority < 0.55 and accuracy > majority + 0.3
    depth_mae = float((out[:, 3].float() - x[:, 3].float()).abs().mean())
    assert loss.ce < 0.3 * first.ce and loss.l1 < 0.5 * first.l1 and depth_mae < 40


PATCHED = {"vae": {"widths": [8, 16, 16], "strides": [4, 3, 3], "patchify": True}}


@pytest.mark.parametrize("act", ["mish", "silu"])
def test_a_patchifying_vae_runs_nothing_at_full_resolution_and_keeps_the_seam(act: str) -> None:
    cfg = named_config("tiny").override(PATCHED | {"vae": PATCHED["vae"] | {"activation": act}})
    vae = PanoramaVAE(cfg).eval()
    x = scenes(2)
    sizes: list[tuple[int, int]] = []
    for m in vae.modules():
        if isinstance(m, _CircularConv):
            m.register_forward_hook(lambda _m, _a, out: sizes.append(tuple(out.shape[-2:])))
    z = vae.encode(x)
    out = vae.decode(z)
    assert z.shape == (2, 64) and out.shape == (2, 5, 180, 360) and out.dtype == torch.uint8
    # the other stages see at most the patch grid; the patch embedding and the head are
    # products over it (checked against their convolutions below)
    assert len(sizes) == 2 + 2 and max(sizes) == (45, 90)
    # every conv still wraps the azimuth (the patch embedding's patches never straddle it)
    inp = panorama_to_input(x[:1])
    with torch.no_grad():
        f = vae.encoder(inp)
        g = vae.encoder(torch.roll(inp, 36, dims=-1))
    torch.testing.assert_close(g, torch.roll(f, 1, dims=-1), rtol=1e-4, atol=1e-5)
    wrapped = {id(m.conv) for m in vae.modules() if isinstance(m, _CircularConv)}
    assert all(id(c) in wrapped for c in vae.modules() if isinstance(c, torch.nn.Conv2d))
    assert any(isinstance(m, torch.nn.Mish) for m in vae.modules()) == (act == "mish")


@pytest.mark.parametrize("variant", ["diffusion", "rgbd_only"])
def test_the_patch_layout_loss_is_the_image_layout_loss(variant: str) -> None:
    """The loss compares the head's patches with the panorama's pixels in patch order: it must
    be the mean over the decoded image (what `forward` returns) exactly."""
    vae = PanoramaVAE(model_config(variant, named_config("tiny").override(PATCHED)))
    x = scenes(2)
    torch.manual_seed(3)
    loss = vae.loss(x)
    torch.manual_seed(3)
    with torch.no_grad():
        rgbd, logits, *_ = vae(x)
    l1 = (rgbd - panorama_to_input(x, use_semantics=False)).abs().mean()
    assert loss.l1 == pytest.approx(float(l1), rel=1e-5)
    if logits is None:
        assert loss.ce == 0.0
    else:
        ce = torch.nn.functional.cross_entropy(logits, x[:, 4].long().clamp(max=7))
        assert loss.ce == pytest.approx(float(ce), rel=1e-5)
    loss.total.backward()
    assert all(p.grad is not None for p in vae.parameters())


def test_the_patch_products_are_the_convolutions_they_replace() -> None:
    """The patch embedding and the head run as matrix products over the pixels in patch order:
    they must equal the modules' own convolutions on the image (and a pixel shuffle)."""
    vae = PanoramaVAE(named_config("tiny").override(PATCHED)).eval()
    x = scenes(2)
    with torch.no_grad():
        inp, pixels = vae._input(x)
        assert pixels is not None and pixels.dtype == torch.uint8
        by_product = vae._embed_patches(inp, 2)
        by_conv = vae.encoder[0](panorama_to_input(x))
        torch.testing.assert_close(by_product, by_conv, rtol=1e-4, atol=1e-5)
        z = vae.encode(x)
        rgbd, logits = vae.decode_logits(z)
        h = vae.decoder(vae.from_latent(z).view(2, -1, *vae.grid))
        image = torch.nn.functional.pixel_shuffle(vae.head(h), 4)
    torch.testing.assert_close(rgbd, torch.sigmoid(image[:, :4]), rtol=1e-4, atol=1e-5)
    assert logits is not None
    torch.testing.assert_close(logits, image[:, 4:], rtol=1e-4, atol=1e-5)


def test_the_loss_under_bf16_autocast(monkeypatch: pytest.MonkeyPatch) -> None:
    """The mixed-precision path (CUDA's bf16 autocast, emulated here by the CPU's): the
    convolutions run in bf16, the loss comes out float32, finite and within a few per cent
    of the float32 loss, and the gradients are finite (a dtype clash between the bf16
    networks and the float32 draws would raise here)."""
    import egonav_model.vae as vae_module

    torch.manual_seed(0)
    vae = PanoramaVAE(named_config("tiny")).train()
    x = scenes(4)
    noise, prior = torch.randn(4, 64), torch.randn(4, 64)
    full = vae.loss(x, noise, prior)
    seen: list[torch.dtype] = []
    hook = vae.encoder[0].conv.register_forward_hook(lambda m, i, o: seen.append(o.dtype))
    monkeypatch.setattr(
        vae_module, "autocast", lambda device, enabled=True: torch.autocast("cpu", torch.bfloat16)
    )
    half = vae.loss(x, noise, prior)
    hook.remove()
    assert seen == [torch.bfloat16]
    assert half.total.dtype == torch.float32 and torch.isfinite(half.total)
    a, b = float(half.total.detach()), float(full.total.detach())
    assert abs(a - b) < 0.05 * abs(b)
    half.total.backward()
    grads = [p.grad for p in vae.parameters() if p.grad is not None]
    assert grads and all(bool(torch.isfinite(g).all()) for g in grads)
