"""The UNet and the diffusion model: shapes for every variant, the null condition, batched
classifier-free guidance, one batched forward a step, the EMA, and the training loss."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import torch
from torch import nn

from egonav_model.config import DIFFUSION_VARIANTS, model_config, named_config
from egonav_model.diffusion import EMA, TrajectoryDiffusion
from egonav_model.errors import ShapeError
from egonav_model.unet1d import ConditionalUnet1D


@pytest.fixture(autouse=True)
def _one_thread() -> Iterator[None]:
    """Small models run faster (and reproducibly) on one thread, on a busy machine too."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def inputs(cfg, b: int = 3, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(b, cfg.future_steps, cfg.target_channels, generator=g)
    past = torch.randn(b, cfg.past_steps, cfg.state_dim, generator=g)
    latent = torch.randn(b, cfg.latent_dim, generator=g) if cfg.use_panorama else None
    return x, past, latent


@pytest.mark.parametrize("variant", DIFFUSION_VARIANTS)
def test_every_variant_maps_its_shapes(variant: str) -> None:
    cfg = model_config(variant, "tiny")
    model = TrajectoryDiffusion(cfg).eval()
    x, past, latent = inputs(cfg)
    out = model(x, torch.tensor([0, 500, 999]), past, latent)
    assert out.shape == (3, 100, 9 if variant in ("no_vm_prediction", "traj_only") else 73)
    assert past.shape[1] == (3 if variant == "markov_past" else 100)
    assert (len(model.unet.attention) == 0) == (variant == "no_attention")
    assert (model.unet.latent_embed is None) == (variant == "traj_only")
    states, latents = model.split_target(out)
    assert states.shape == (3, 100, 9) and (latents is None) == (out.shape[-1] == 9)


def test_a_trained_unet_depends_on_its_conditions_and_the_null_ignores_them() -> None:
    cfg = named_config("tiny")
    unet = TrajectoryDiffusion(cfg).unet
    torch.nn.init.normal_(unet.out.weight, std=0.1)  # the head starts at zero (eps = x_t)
    x, past, latent = inputs(cfg)
    assert latent is not None
    with torch.no_grad():
        base = unet(x, 500, past, latent)
        assert not torch.allclose(base, unet(x, 500, past + 1, latent), atol=1e-4)
        assert not torch.allclose(base, unet(x, 500, past, latent + 1), atol=1e-4)
        assert not torch.allclose(base, unet(x, 10, past, latent), atol=1e-4)
        drop = torch.zeros(3, dtype=torch.bool)
        torch.testing.assert_close(
            unet(x, 500, past, latent, drop), unet(x, 500, past + 1, latent - 2, drop)
        )


def test_shapes_are_checked() -> None:
    cfg = named_config("tiny")
    model = TrajectoryDiffusion(cfg)
    x, past, latent = inputs(cfg)
    with pytest.raises(ShapeError, match=r"past has shape \(3, 50, 9\), the model expects"):
        model.sample(past[:, :50], latent)
    with pytest.raises(ShapeError, match="conditioned on the panorama; pass latent"):
        model.sample(past, None)
    with pytest.raises(ShapeError, match=r"sample has shape \(3, 100, 9\)"):
        model(x[..., :9], 5, past, latent)
    with pytest.raises(ShapeError, match="horizon 30 is not a multiple of 4"):
        ConditionalUnet1D(9, 30, 10, 9, 0, cfg.override({"unet": {"widths": [8, 16, 32]}}).unet)


def count_forwards(model: TrajectoryDiffusion) -> list[int]:
    batches: list[int] = []
    model.unet.register_forward_hook(lambda _m, args, _out: batches.append(args[0].shape[0]))
    return batches


def test_guidance_is_one_batched_pass_equal_to_two_separate_ones() -> None:
    cfg = named_config("tiny")
    model = TrajectoryDiffusion(cfg).eval()
    torch.nn.init.normal_(model.unet.out.weight, std=0.1)
    torch.nn.init.normal_(model.unet.null_past, std=1.0)
    x, past, latent = inputs(cfg)
    batches = count_forwards(model)
    with torch.no_grad():
        guided = model.guided_noise(x, 300, past, latent, 2.5)
        assert batches == [6]
        cond = model.unet(x, 300, past, latent)
        uncond = model.unet(x, 300, past, latent, torch.zeros(3, dtype=torch.bool))
        torch.testing.assert_close(guided, uncond + 2.5 * (cond - uncond), rtol=1e-4, atol=1e-5)
        assert not torch.allclose(guided, cond, atol=1e-3)
        batches.clear()
        torch.testing.assert_close(model.guided_noise(x, 300, past, latent, 1.0), cond)
        assert batches == [3]  # scale 1: the conditional pass alone
        batches.clear()
        torch.testing.assert_close(model.guided_noise(x, 300, past, latent, 0.0), uncond)
        assert batches == [3]  # scale 0: the unconditional pass alone


def test_sample_batches_every_sample_into_one_forward_a_step() -> None:
    cfg = named_config("tiny")
    model = TrajectoryDiffusion(cfg).eval()
    _, past, latent = inputs(cfg, b=2)
    batches = count_forwards(model)
    g = torch.Generator().manual_seed(0)
    out = model.sample(past, latent, n_samples=15, sampler="hybrid", generator=g)
    assert out.shape == (2, 15, 100, 73)
    assert batches == [30] * 25  # 20 DDIM + 5 DDPM steps, 2 x 15 samples each
    again = model.sample(past, latent, 15, "hybrid", generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(out, again)
    assert not torch.allclose(out[:, 0], out[:, 1])  # the samples differ
    batches.clear()
    model.sample(past, latent, 4, "hybrid", guidance_scale=2.0)
    assert batches == [16] * 25  # both guidance branches in the same forward
    batches.clear()
    model.sample(past, latent, 4, "ddim", steps=10)
    assert batches == [8] * 10
    # guidance in an interval: both branches at the steps t >= 500, the conditional pass below
    batches.clear()
    model.sample(past, latent, 4, "hybrid", guidance_scale=0.5, guidance_from_t=500)
    noisy = [t >= 500 for t in model.sampler("hybrid").timesteps]
    assert 0 < sum(noisy) < len(noisy)
    assert batches == [16 if n else 8 for n in noisy]
    # scale 0 is the unconditional model alone: one pass
    batches.clear()
    model.sample(past, latent, 4, "hybrid", guidance_scale=0.0, guidance_from_t=500)
    assert batches == [8] * len(noisy)


@pytest.mark.parametrize("variant", ["diffusion", "traj_only"])
def test_the_sampler_embeds_the_condition_once_a_call(variant: str) -> None:
    """The past and latent embeddings run once a sample call, on the windows alone, and each
    step's precomputed block conditions give the plain forward's noise."""
    cfg = model_config(variant, "tiny")
    model = TrajectoryDiffusion(cfg).eval()
    torch.nn.init.normal_(model.unet.out.weight, std=0.1)
    torch.nn.init.normal_(model.unet.null_past, std=1.0)
    _, past, latent = inputs(cfg, b=2)
    rows: list[int] = []
    model.unet.past_embed.register_forward_hook(lambda _m, args, _o: rows.append(args[0].shape[0]))
    model.sample(past, latent, 4, "hybrid")
    assert rows == [2]  # once, on the 2 windows (not at each of 25 steps on 8 rows)
    rows.clear()
    model.sample(past, latent, 4, "hybrid", guidance_scale=2.0)
    assert rows == [4]  # the conditional and the null rows
    x = torch.randn(8, cfg.future_steps, cfg.target_channels)
    past_n = past.repeat_interleave(4, 0)
    latent_n = None if latent is None else latent.repeat_interleave(4, 0)
    steps = [999, 500, 3]
    for scales in ([1.0] * 3, [2.0] * 3, [2.0, 1.0, 0.5], [0.0, 1.0, 0.5], [0.0] * 3):
        conditions = model.step_conditions(steps, past, latent, 4, scales)
        with torch.no_grad():
            for t, g, condition in zip(steps, scales, conditions, strict=True):
                cached = model.guided_noise(x, t, past_n, latent_n, g, condition)
                plain = model.guided_noise(x, t, past_n, latent_n, g)
                torch.testing.assert_close(cached, plain, rtol=1e-4, atol=1e-5)
    with pytest.raises(ShapeError, match="conditioned blocks"):
        model.unet(x, 5, past_n, latent_n, condition=[torch.zeros(8, 32)])


def test_the_cpu_attention_equals_the_fused_kernel() -> None:
    from egonav_model.unet1d import _SelfAttention

    attn = _SelfAttention(32, 4)
    x = torch.randn(3, 25, 32, requires_grad=True)
    q, k, v = attn.qkv(x).view(3, 25, 3, 4, 8).permute(2, 0, 3, 1, 4)
    fused = torch.nn.functional.scaled_dot_product_attention(q, k, v)
    want = attn.out(fused.transpose(1, 2).reshape(3, 25, 32))
    got = attn(x)
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
    (g_got,) = torch.autograd.grad(got.sum(), x, retain_graph=True)
    (g_want,) = torch.autograd.grad(want.sum(), x)
    torch.testing.assert_close(g_got, g_want, rtol=1e-4, atol=1e-5)


def test_the_silu_unet_maps_the_same_shapes_without_mish() -> None:
    cfg = named_config("tiny").override({"unet": {"activation": "silu"}})
    model = TrajectoryDiffusion(cfg).eval()
    x, past, latent = inputs(cfg)
    assert model(x, torch.tensor([0, 500, 999]), past, latent).shape == x.shape
    assert not any(isinstance(m, torch.nn.Mish) for m in model.modules())
    assert any(isinstance(m, torch.nn.SiLU) for m in model.modules())


def test_training_drops_both_conditions_for_a_tenth_of_the_samples() -> None:
    cfg = named_config("tiny")
    model = TrajectoryDiffusion(cfg)
    kept: list[torch.Tensor] = []
    model.unet.register_forward_hook(lambda _m, args, _o: kept.append(args[4]))
    x, past, latent = inputs(cfg, b=500)
    loss = model.loss(x, past, latent, generator=torch.Generator().manual_seed(0))
    assert loss.ndim == 0 and torch.isfinite(loss) and loss.requires_grad
    share = 1 - float(kept[0].float().mean())
    assert 0.07 < share < 0.13


def test_ema_follows_the_warmed_up_decay() -> None:
    model = torch.nn.Linear(2, 1)
    ema = EMA(model, decay=0.999)
    w0 = model.weight.detach().clone()
    with torch.no_grad():
        model.weight.add_(1.0)
    ema.update(model)  # decay min(0.999, 2 / 11)
    torch.testing.assert_close(ema.module.weight, w0 + (1 - 2 / 11))
    with torch.no_grad():
        model.weight.add_(1.0)
    ema.update(model)  # decay 3 / 12 on the new weights w0 + 2
    want = (w0 + 1 - 2 / 11) * 3 / 12 + (w0 + 2) * 9 / 12
    torch.testing.assert_close(ema.module.weight, want)
    assert not ema.module.weight.requires_grad


@pytest.mark.parametrize(
    ("balance", "weight"), [("channels", 0.5), ("groups", 0.5), ("groups", 0.8)]
)
def test_the_loss_weighs_states_and_latents_as_configured(balance: str, weight: float) -> None:
    """Errors only on the states: `channels` weighs them 9/73, `groups` by `state_weight`. A
    loss that ignored the setting, or swapped the groups, gives another figure."""
    changes = {"loss_balance": balance, "state_weight": weight}
    cfg = named_config("tiny").override({"diffusion": changes})
    model = TrajectoryDiffusion(cfg)
    x, past, latent = inputs(cfg, b=2)
    pred = torch.randn_like(x)
    model.unet.forward = lambda *args, **kw: pred  # type: ignore[method-assign]
    target = pred.clone()  # the prediction matches the latents and misses every state by 3
    target[..., :9] += 3.0
    assert cfg.diffusion.prediction_type == "sample"
    loss = model.loss(target, past, latent, generator=torch.Generator().manual_seed(0))
    per_state = 3.0 - 0.5  # Smooth L1 (beta 1) of an error of 3
    expected = per_state * (9 / 73 if balance == "channels" else weight)
    assert float(loss) == pytest.approx(expected, rel=1e-4)


def test_the_dct_basis_is_scipys_orthonormal_dct() -> None:
    from scipy.fft import dct

    from egonav_model.unet1d import dct_basis

    basis = dct_basis(100, 25).double()
    ref = dct(np.eye(100), norm="ortho", axis=0)[:25]  # row k: the k-th DCT-II basis vector
    np.testing.assert_allclose(basis.numpy(), ref, atol=1e-6)
    torch.testing.assert_close(basis @ basis.T, torch.eye(25, dtype=torch.float64), atol=1e-6,
                               rtol=0)  # fmt: skip


def test_the_x0_model_skips_its_input_by_c_skip_and_smooths_its_output() -> None:
    """With the features' part of the output layer zeroed, the x0 UNet returns
    P (c_skip(t) x_t): its input scaled by c_skip (about 1 at t = 0, about 0 at t = 999)
    and projected on the slow DCT components. A skip without the scale, or no
    projection, gives other numbers."""
    from egonav_model.diffusion import skip_scale
    from egonav_model.unet1d import dct_basis

    cfg = named_config("tiny")
    assert cfg.diffusion.prediction_type == "sample" and cfg.temporal_basis == 13
    model = TrajectoryDiffusion(cfg).eval()
    unet = model.unet
    with torch.no_grad():
        unet.out.weight[:, : unet.out.weight.shape[1] - cfg.target_channels].zero_()
    c = skip_scale(model.alphas_cumprod, cfg.diffusion.skip_data_std)
    assert abs(float(c[0]) - 1.0) < 2e-3 and float(c[-1]) < 1e-3
    assert bool((c[1:] <= c[:-1]).all())  # fades with the noise
    x, past, latent = inputs(cfg, b=2)
    basis = dct_basis(100, 13)
    project = basis.T @ basis
    with torch.no_grad():
        for t in (0, 300, 999):
            out = unet(x, torch.tensor([t, t]), past, latent)
            want = torch.einsum("ts,bsc->btc", project, c[t] * x)
            torch.testing.assert_close(out, want, atol=1e-5, rtol=1e-4)
            # smooth: nothing of the output lies outside the 13 slow components
            torch.testing.assert_close(torch.einsum("ts,bsc->btc", project, out), out,
                                       atol=1e-5, rtol=1e-4)  # fmt: skip


def test_the_smoothing_band_sets_the_components_and_the_noise_model_has_none() -> None:
    cfg = named_config("cpu")
    assert cfg.temporal_basis == 13  # 1.2 Hz over 5 s: floor(2 x 1.2 x 5) + 1
    short = cfg.override({"past_steps": 20, "future_steps": 20})
    assert short.temporal_basis == 3  # 1 s
    assert cfg.override({"diffusion": {"smooth_hz": 0.0}}).temporal_basis == 0
    eps = named_config("paper")
    assert eps.temporal_basis == 0 and not eps.diffusion.scaled_skip
    model = TrajectoryDiffusion(model_config("traj_only", named_config("tiny").override(
        {"diffusion": {"prediction_type": "epsilon"}})))  # fmt: skip
    assert model.unet.projection is None and model.unet.input_skip is None


def test_the_loss_and_sampling_under_bf16_autocast(monkeypatch: pytest.MonkeyPatch) -> None:
    """The mixed-precision path (CUDA's bf16 autocast, emulated by the CPU's): the UNet runs
    in bf16, the loss comes out float32 within a few per cent of the float32 one with finite
    gradients, and a sampler's output is float32 and finite."""
    import egonav_model.diffusion as diffusion_module

    cfg = named_config("tiny")
    model = TrajectoryDiffusion(cfg)
    torch.nn.init.normal_(model.unet.out.weight, std=0.1)
    x, past, latent = inputs(cfg)
    gen = torch.Generator().manual_seed(3)
    draws = model.draw(3, gen, torch.device("cpu"))
    full = model.loss(x, past, latent, draws=draws)
    seen: list[torch.dtype] = []
    hook = model.unet.out.register_forward_hook(lambda m, i, o: seen.append(o.dtype))
    monkeypatch.setattr(
        diffusion_module,
        "autocast",
        lambda device, enabled=True: torch.autocast("cpu", torch.bfloat16),
    )
    half = model.loss(x, past, latent, draws=draws)
    assert seen == [torch.bfloat16]
    assert half.dtype == torch.float32 and torch.isfinite(half)
    a, b = float(half.detach()), float(full.detach())
    assert abs(a - b) < 0.05 * abs(b)
    half.backward()
    assert all(bool(torch.isfinite(p.grad).all()) for p in model.parameters() if p.grad is not None)
    hook.remove()
    with torch.no_grad():
        out = model.eval().sample(past, latent, n_samples=2, sampler="ddim", steps=3)
    assert out.dtype == torch.float32 and bool(torch.isfinite(out).all())


def test_the_channels_last_convolutions_equal_the_1d_modules() -> None:
    """The UNet runs its Conv1d and ConvTranspose1d layers as 2-D convolutions of one row in
    channels-last memory: the same numbers as the 1-D modules with the same weights, strides
    and paddings included, and the layout changes are views of the (B, T, C) memory."""
    from egonav_model.unet1d import _RowConv1d, _RowConvTranspose1d, _rows, _sequence

    torch.manual_seed(0)
    x = torch.randn(3, 20, 7)  # (B, T, C)
    rows = _rows(x)
    assert rows.shape == (3, 7, 1, 20) and rows.data_ptr() == x.data_ptr()
    assert torch.equal(_sequence(rows), x)
    for args in ((7, 5, 3, 1, 1), (7, 7, 3, 2, 1), (7, 4, 1, 1, 0)):
        ref, ours = nn.Conv1d(*args), _RowConv1d(*args)
        ours.load_state_dict(ref.state_dict())
        got = ours(rows)
        assert got.is_contiguous(memory_format=torch.channels_last)
        torch.testing.assert_close(got.squeeze(2), ref(x.transpose(1, 2)), rtol=1e-5, atol=1e-5)
    ref_up, up = nn.ConvTranspose1d(7, 6, 4, 2, 1), _RowConvTranspose1d(7, 6, 4, 2, 1)
    up.load_state_dict(ref_up.state_dict())
    torch.testing.assert_close(up(rows).squeeze(2), ref_up(x.transpose(1, 2)), rtol=1e-5, atol=1e-5)
