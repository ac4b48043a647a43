"""The learning check of issue 9: the tiny model memorises a handful of windows.

Eight synthetic walks in the ego frame (the pose at t = 0 is the origin, heading +x), each with
its own speed (0.8 .. 1.6 m/s) and turn rate (-0.8 .. 0.8 rad/s), 20 past and 20 future steps
at 20 Hz (1 s each way: shorter than the paper's 100 + 100 so that training and 1000-step DDPM
sampling fit a CPU test), min-max normalised. The futures differ by 16 cm on average from their
mean, so memorising them needs the condition; the swap test checks that it is used.

The tiny `traj_only` model trains on the 8 windows (each 4 times a batch) for 1500 steps with
AdamW at the config's learning rate and samples with its EMA (decay from the config).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from egonav_model.config import ModelConfig, model_config, named_config
from egonav_model.diffusion import EMA, TrajectoryDiffusion
from egonav_model.normalize import Normalizer

PAST, FUTURE, N_WINDOWS, REPEAT, STEPS = 20, 20, 8, 4, 1500
FIXED_T = (50, 100, 200, 500)


def walks(n: int = N_WINDOWS, seed: int = 0) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """n walks (xyz, ortho6d of the heading) in the ego frame of their last past step:
    past (n, PAST, 9), future (n, FUTURE, 9)."""
    rng = np.random.default_rng(seed)
    rate = 20.0
    t = (np.arange(PAST + FUTURE) - (PAST - 1)) / rate
    out = []
    for i in range(n):
        speed = 0.8 + 0.8 * i / (n - 1)
        turn = np.linspace(-0.8, 0.8, n)[(3 * i) % n] + rng.normal(0, 0.05)
        yaw = turn * t
        x, y = np.cumsum(speed * np.cos(yaw) / rate), np.cumsum(speed * np.sin(yaw) / rate)
        x, y = x - x[PAST - 1], y - y[PAST - 1]
        z = 0.02 * np.sin(4 * np.pi * t)
        c, s, zero = np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)
        out.append(np.stack([x, y, z, c, s, zero, -s, c, zero], -1))
    states = np.stack(out).astype(np.float32)
    return states[:, :PAST], states[:, PAST:]


def tiny_config() -> ModelConfig:
    """The tiny model with the paper's objective (the noise) on the states themselves (these
    checks normalise the windows here, not through targets.py): these checks measure the noise
    error, so they pin it; the x0 objective of the CPU configs is checked by the samplers'
    golden tests and the bench."""
    base = named_config("tiny").override(
        {
            "past_steps": PAST,
            "future_steps": FUTURE,
            "diffusion": {"prediction_type": "epsilon", "state_target": "states"},
        }
    )
    return model_config("traj_only", base)


def position_error_m(norm: Normalizer, samples: Tensor, future: NDArray[np.float32]) -> float:
    """Mean distance (m) between sampled positions (B, n, F, C) and the true ones (B, F, 9)."""
    pos = norm.denormalize(samples.numpy())[..., :3]
    return float(np.linalg.norm(pos - future[:, None, :, :3], axis=-1).mean())


def fixed_t_loss(model: TrajectoryDiffusion, target: Tensor, past: Tensor) -> float:
    """Mean Smooth L1 on the noise at FIXED_T, with fixed noise."""
    noise = torch.randn(target.shape, generator=torch.Generator().manual_seed(1))
    losses = []
    with torch.no_grad():
        for t in FIXED_T:
            ts = torch.full((target.shape[0],), t)
            pred = model.unet(model.add_noise(target, noise, ts), ts, past)
            losses.append(nn.functional.smooth_l1_loss(pred, noise).item())
    return float(np.mean(losses))


@dataclass
class Trained:
    model: TrajectoryDiffusion
    norm: Normalizer
    past: Tensor
    future: Tensor
    future_m: NDArray[np.float32]
    fixed_t_before: float
    fixed_t_after: float
    losses: list[float]


@pytest.fixture
def threads() -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def trained() -> Iterator[Trained]:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    past_m, future_m = walks()
    norm = Normalizer.fit(np.concatenate([past_m, future_m], 1), "minmax")
    past = torch.tensor(norm.normalize(past_m), dtype=torch.float32)
    future = torch.tensor(norm.normalize(future_m), dtype=torch.float32)
    cfg = tiny_config()
    torch.manual_seed(0)
    model = TrajectoryDiffusion(cfg)
    before_loss = fixed_t_loss(model, future, past)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.train.lr, weight_decay=0.0)
    ema = EMA(model, cfg.train.ema_decay)
    gen = torch.Generator().manual_seed(0)
    batch_past, batch_future = past.repeat(REPEAT, 1, 1), future.repeat(REPEAT, 1, 1)
    losses = []
    for _ in range(STEPS):
        loss = model.loss(batch_future, batch_past, generator=gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
        ema.update(model)
        losses.append(loss.item())
    trained_model = ema.module
    assert isinstance(trained_model, TrajectoryDiffusion)
    after_loss = fixed_t_loss(trained_model, future, past)
    yield Trained(trained_model, norm, past, future, future_m, before_loss, after_loss, losses)
    torch.set_num_threads(before)


def test_condition_reaches_the_output_at_init(threads: None) -> None:
    """An untrained model's noise prediction depends on the past (gradient and value)."""
    past_m, future_m = walks()
    norm = Normalizer.fit(np.concatenate([past_m, future_m], 1), "minmax")
    past = torch.tensor(norm.normalize(past_m), dtype=torch.float32)
    torch.manual_seed(0)
    model = TrajectoryDiffusion(tiny_config())
    x = torch.randn(N_WINDOWS, FUTURE, 9)
    for t in (999, 500, 10):
        p = past.clone().requires_grad_(True)
        eps = model(x, t, p)
        (grad,) = torch.autograd.grad(eps.square().sum(), p)
        assert grad.abs().mean() > 1e-4, t
        with torch.no_grad():
            swapped = model(x, t, past.roll(1, 0))
            null = model(x, t, past, keep_cond=torch.zeros(N_WINDOWS, dtype=torch.bool))
        assert (eps - swapped).abs().mean() > 1e-4, t
        assert (eps - null).abs().mean() > 1e-4, t


@pytest.mark.slow
def test_tiny_model_memorises_windows(trained: Trained) -> None:
    ratio = trained.fixed_t_before / trained.fixed_t_after
    first, last = np.mean(trained.losses[:50]), np.mean(trained.losses[-50:])
    print(
        f"fixed-t loss {trained.fixed_t_before:.4f} -> {trained.fixed_t_after:.4f} (x{ratio:.0f}); "
        f"first/last 50 steps {first:.4f} -> {last:.4f} (x{first / last:.1f})"
    )
    assert ratio >= 10
    assert last < first / 5

    gen = torch.Generator().manual_seed(0)
    # own pasts and the pasts rolled by one window, one batch
    pasts = torch.cat([trained.past, trained.past.roll(1, 0)])
    samples = trained.model.sample(pasts, None, n_samples=4, sampler="ddpm", generator=gen)
    own, swapped = samples[:N_WINDOWS], samples[N_WINDOWS:]
    fut = trained.future_m
    err = position_error_m(trained.norm, own, fut)
    err_swapped = position_error_m(trained.norm, swapped, np.roll(fut, 1, 0))
    err_wrong = position_error_m(trained.norm, swapped, fut)
    spread = float(np.linalg.norm(fut[..., :3] - fut[..., :3].mean(0), axis=-1).mean())
    print(
        f"DDPM 1000: {100 * err:.1f} cm; swapped pasts: {100 * err_swapped:.1f} cm from the "
        f"swapped futures, {100 * err_wrong:.1f} cm from the original; spread {100 * spread:.1f} cm"
    )
    assert err < 0.10
    # swapping the pasts swaps the samples
    assert err_swapped < 0.10
    assert err_wrong > 2 * err_swapped

    hybrid = trained.model.sample(trained.past, None, n_samples=4, sampler="hybrid", generator=gen)
    err_h = position_error_m(trained.norm, hybrid, fut)
    print(f"hybrid 20+5: {100 * err_h:.1f} cm")
    assert err_h < 0.10


@pytest.mark.slow
def test_trained_prediction_depends_on_the_condition(trained: Trained) -> None:
    """After training, the noise prediction at a mid timestep follows the past: with the
    right past it is closer to the true noise than with another window's or the null one."""
    model, past, future = trained.model, trained.past, trained.future
    noise = torch.randn(future.shape, generator=torch.Generator().manual_seed(2))
    for t in (200, 500):
        ts = torch.full((N_WINDOWS,), t)
        x = model.add_noise(future, noise, ts)
        keep = torch.zeros(N_WINDOWS, dtype=torch.bool)
        with torch.no_grad():
            right = (model(x, ts, past) - noise).abs().mean().item()
            wrong = (model(x, ts, past.roll(1, 0)) - noise).abs().mean().item()
            null = (model(x, ts, past, keep_cond=keep) - noise).abs().mean().item()
        print(f"t={t}: |eps error| right {right:.4f}, wrong past {wrong:.4f}, null {null:.4f}")
        assert wrong > 2 * right
        if t == 500:  # at t = 200 x_t alone already tells the 8 windows apart fairly well
            assert null > 1.5 * right


def _fit(cfg: ModelConfig, steps: int) -> tuple[TrajectoryDiffusion, Normalizer, Tensor]:
    """The model of `cfg` trained on the 8 walks for `steps` steps; returns its EMA copy,
    the normaliser and the normalised pasts."""
    past_m, future_m = walks()
    norm = Normalizer.fit(np.concatenate([past_m, future_m], 1), "minmax")
    past = torch.tensor(norm.normalize(past_m), dtype=torch.float32)
    future = torch.tensor(norm.normalize(future_m), dtype=torch.float32)
    torch.manual_seed(0)
    model = TrajectoryDiffusion(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.train.lr, weight_decay=0.0)
    ema = EMA(model, cfg.train.ema_decay)
    gen = torch.Generator().manual_seed(0)
    batch_past, batch_future = past.repeat(REPEAT, 1, 1), future.repeat(REPEAT, 1, 1)
    for _ in range(steps):
        loss = model.loss(batch_future, batch_past, generator=gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
        ema.update(model)
    out = ema.module
    assert isinstance(out, TrajectoryDiffusion)
    return out, norm, past


@pytest.mark.slow
def test_the_x0_model_memorises_windows_smoothly(threads: None) -> None:
    """The CPU configs' objective (x0, scaled input skip, smoothed output: 3 components over
    these 1 s futures): after 1000 steps (two thirds of the noise model's budget) the hybrid
    and DDIM samples of the memorised windows lie within 10 cm of their futures (measured
    5.3 and 7.9 cm) and are about as smooth as the walks. The same x0 model with the plain
    input skip and no smoothing, at the same budget, is jagged: the noise of x_t reaches its
    output."""
    base = named_config("tiny").override({"past_steps": PAST, "future_steps": FUTURE})
    cfg = model_config("traj_only", base)
    assert cfg.diffusion.prediction_type == "sample" and 0 < cfg.temporal_basis < FUTURE
    plain = cfg.override({"diffusion": {"scaled_skip": False, "smooth_hz": 0.0}})
    _, future_m = walks()
    truth_jerk = float(np.linalg.norm(np.diff(future_m[..., :3], 2, axis=1), axis=-1).mean())
    errors, jerks = {}, {}
    for name, c in (("x0", cfg), ("plain", plain)):
        model, norm, past = _fit(c, 1000)
        gen = torch.Generator().manual_seed(0)
        for sampler in ("hybrid", "ddim"):
            s = model.sample(past, None, n_samples=4, sampler=sampler, generator=gen)
            errors[name, sampler] = position_error_m(norm, s, future_m)
            pos = norm.denormalize(s.numpy())[..., :3]
            jerks[name, sampler] = float(np.linalg.norm(np.diff(pos, 2, axis=2), axis=-1).mean())
    print(
        {f"{k[0]}/{k[1]}": f"{100 * v:.1f} cm" for k, v in errors.items()},
        {f"{k[0]}/{k[1]}": f"{1000 * v:.1f} mm" for k, v in jerks.items()},
        f"truth {1000 * truth_jerk:.1f} mm",
    )
    for sampler in ("hybrid", "ddim"):
        assert errors["x0", sampler] < 0.10
        assert jerks["x0", sampler] < 2 * truth_jerk
        assert jerks["plain", sampler] > 2 * jerks["x0", sampler]
