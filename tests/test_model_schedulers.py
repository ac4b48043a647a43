"""Samplers: the timesteps each one visits, single steps against hand formulas and diffusers,
and golden sampling runs with an analytic model whose exact posterior is known.

Data distribution N(mu, s^2) in one dimension: x_t ~ N(sqrt(abar) mu, abar s^2 + 1 - abar), and
the exact noise prediction is E[eps | x_t] = sqrt(1 - abar) (x_t - sqrt(abar) mu) /
(abar s^2 + 1 - abar). A correct sampler fed this model returns samples of N(mu, s^2).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from egonav_model.config import DiffusionConfig
from egonav_model.errors import ConfigError
from egonav_model.schedulers import (
    DDIMSampler,
    DDPMSampler,
    HybridSampler,
    ddim_step,
    diffusers_ddim,
    make_noise_scheduler,
    make_sampler,
)

MU, S = 2.0, 0.5
UNCLIPPED = DiffusionConfig(clip_sample=False, prediction_type="epsilon")


def exact_eps(x: torch.Tensor, t: int, acp: torch.Tensor) -> torch.Tensor:
    ab = acp[t].double()
    return (1 - ab).sqrt() * (x - ab.sqrt() * MU) / (ab * S * S + 1 - ab)


def run(sampler, acp: torch.Tensor, n: int = 10_000, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 1, generator=g, dtype=torch.float64)
    for t in sampler.timesteps:
        x = sampler.step(exact_eps(x, t, acp), t, x, g)
    return x


def test_hybrid_timesteps_are_ddim_down_to_k_then_every_ddpm_step() -> None:
    h = HybridSampler(UNCLIPPED, 20, 5)
    ts = h.timesteps
    assert len(ts) == 25 and ts[0] == 999
    assert ts[20:] == [4, 3, 2, 1, 0]
    assert ts[:20] == [int(v) for v in np.round(np.linspace(999, 4, 21))[:-1]]
    assert all(a > b for a, b in itertools.pairwise(ts))
    # the last DDIM jump lands exactly on the first DDPM timestep (the paper's step k = 5)
    assert h.ddim.grid[-1] == 4 and h.ddim.timesteps[-1] == 54
    h10 = HybridSampler(UNCLIPPED, 20, 10)
    assert h10.timesteps[20:] == list(range(9, -1, -1)) and h10.ddim.grid[-1] == 9
    # k = 0 is DDIM to x_0
    assert HybridSampler(UNCLIPPED, 20, 0).timesteps == DDIMSampler(UNCLIPPED, 20).timesteps


def test_ddim_timesteps_are_diffusers_trailing_spacing() -> None:
    ref = diffusers_ddim(UNCLIPPED)
    for n in (10, 20, 50):
        ref.set_timesteps(n)
        assert DDIMSampler(UNCLIPPED, n).timesteps == ref.timesteps.tolist()
    assert DDPMSampler(UNCLIPPED).timesteps == list(range(999, -1, -1))


@pytest.mark.parametrize("clip", [False, True])
def test_ddim_steps_match_diffusers_step_by_step(clip: bool) -> None:
    cfg = DiffusionConfig(clip_sample=clip, clip_sample_range=1.0, prediction_type="epsilon")
    ours = DDIMSampler(cfg, 20)
    ref = diffusers_ddim(cfg)
    ref.set_timesteps(20)
    g = torch.Generator().manual_seed(1)
    x = torch.randn(3, 100, 9, generator=g)
    for t in ours.timesteps:
        eps = torch.randn(x.shape, generator=g)
        mine = ours.step(eps, t, x)
        theirs = ref.step(eps, t, x, eta=0.0).prev_sample
        torch.testing.assert_close(mine, theirs, rtol=1e-5, atol=1e-5)
        x = mine


def test_ddim_step_is_the_hand_formula() -> None:
    acp = make_noise_scheduler(UNCLIPPED).alphas_cumprod
    x, eps = torch.tensor([0.3, -1.2]), torch.tensor([0.5, 0.1])
    a_t, a_p = float(acp[500]), float(acp[450])
    x0 = (x - (1 - a_t) ** 0.5 * eps) / a_t**0.5
    want = a_p**0.5 * x0 + (1 - a_p) ** 0.5 * eps
    torch.testing.assert_close(ddim_step(acp, eps, 500, 450, x), want)
    # to x_0 (prev = -1): alpha_bar = 1, the step returns the predicted clean sample
    torch.testing.assert_close(ddim_step(acp, eps, 500, -1, x), x0)
    clipped = ddim_step(acp, eps, 500, -1, x * 50, clip_range=1.0)
    assert clipped.abs().max() <= 1.0


def test_ddpm_step_uses_the_fixed_small_variance() -> None:
    sampler = DDPMSampler(UNCLIPPED)
    acp = sampler.scheduler.alphas_cumprod.double()
    x = torch.tensor([[0.7], [-0.4]], dtype=torch.float64)
    eps, t = torch.tensor([[0.2], [0.9]], dtype=torch.float64), 300
    out = sampler.step(eps, t, x, torch.Generator().manual_seed(5))
    z = torch.randn(2, 1, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    a_t, a_p = acp[t], acp[t - 1]
    alpha, beta = a_t / a_p, 1 - a_t / a_p
    mean = (x - beta / (1 - a_t).sqrt() * eps) / alpha.sqrt()  # the paper's equation
    var = (1 - a_p) / (1 - a_t) * beta  # beta_tilde: a variance, its root scales z
    torch.testing.assert_close(out, mean + var.sqrt() * z, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("schedule", ["squaredcos_cap_v2", "linear"])
def test_ddpm_reproduces_the_data_distribution(schedule: str) -> None:
    cfg = DiffusionConfig(clip_sample=False, beta_schedule=schedule, prediction_type="epsilon")
    s = DDPMSampler(cfg)
    x = run(s, s.scheduler.alphas_cumprod)
    assert abs(float(x.mean()) - MU) < 0.02  # 4 standard errors
    assert abs(float(x.std()) / S - 1) < 0.03


def exact_ddim_map(grid: list[int], acp: torch.Tensor) -> tuple[float, float]:
    """DDIM with the exact eps is affine in x_T: x_0 = a x_T + b; returns (b, |a|), i.e. the
    mean and std of its samples, composed by hand from DDIM eq. 12."""
    a, b = 1.0, 0.0
    for t, prev in itertools.pairwise(grid):
        ab = float(acp[t])
        ap = float(acp[prev]) if prev >= 0 else 1.0
        den = ab * S * S + 1 - ab
        ce, de = (1 - ab) ** 0.5 / den, -((1 - ab) ** 0.5) * ab**0.5 * MU / den  # eps = ce x + de
        cx0, dx0 = (1 - (1 - ab) ** 0.5 * ce) / ab**0.5, -((1 - ab) ** 0.5) * de / ab**0.5
        cx = ap**0.5 * cx0 + (1 - ap) ** 0.5 * ce
        dx = ap**0.5 * dx0 + (1 - ap) ** 0.5 * de
        a, b = cx * a, cx * b + dx
    return b, abs(a)


@pytest.mark.parametrize("steps", [20, 50])
def test_ddim_matches_its_exact_affine_map_and_nears_the_data(steps: int) -> None:
    s = DDIMSampler(UNCLIPPED, steps)
    x = run(s, s.alphas_cumprod)
    mean, std = exact_ddim_map(s.grid, s.alphas_cumprod.double())
    assert abs(float(x.mean()) - mean) < 0.01 and abs(float(x.std()) / std - 1) < 0.01
    assert abs(mean - MU) < 0.02 and abs(std / S - 1) < 0.1


def test_hybrid_reproduces_the_data_distribution() -> None:
    s = HybridSampler(UNCLIPPED, 20, 5)
    x = run(s, s.ddim.alphas_cumprod)
    assert abs(float(x.mean()) - MU) < 0.02
    assert abs(float(x.std()) / S - 1) < 0.1
    # DDIM alone ends deterministic: two noise seeds, same x_T, same output; the hybrid's
    # DDPM tail draws fresh noise
    x_t = torch.randn(8, 1, generator=torch.Generator().manual_seed(2), dtype=torch.float64)

    def from_x(sampler, seed: int) -> torch.Tensor:
        g, x = torch.Generator().manual_seed(seed), x_t.clone()
        for t in sampler.timesteps:
            x = sampler.step(exact_eps(x, t, s.ddim.alphas_cumprod), t, x, g)
        return x

    d = DDIMSampler(UNCLIPPED, 20)
    torch.testing.assert_close(from_x(d, 0), from_x(d, 1))
    assert not torch.allclose(from_x(s, 0), from_x(s, 1))


def test_make_sampler_names_and_errors() -> None:
    assert make_sampler("hybrid", UNCLIPPED, steps=20, ddpm_steps=10).timesteps[-10:] == list(
        range(9, -1, -1)
    )
    assert len(make_sampler("ddim", UNCLIPPED, steps=30).timesteps) == 30
    assert make_sampler("ddpm", UNCLIPPED, steps=10).timesteps[:2] == [900, 800]
    with pytest.raises(ConfigError, match="unknown sampler 'euler'; the samplers are ddpm"):
        make_sampler("euler", UNCLIPPED)
    with pytest.raises(ConfigError, match="do not fit between timestep 999"):
        make_sampler("hybrid", UNCLIPPED, steps=996, ddpm_steps=5)


def exact_x0(x: torch.Tensor, t: int, acp: torch.Tensor) -> torch.Tensor:
    """E[x0 | x_t] of the same Gaussian: what a perfect `sample`-predicting model returns."""
    ab = acp[t].double()
    return (x - (1 - ab).sqrt() * exact_eps(x, t, acp)) / ab.sqrt()


@pytest.mark.parametrize("name", ["ddim", "hybrid", "ddpm"])
def test_x0_prediction_samples_the_same_distribution(name: str) -> None:
    """A model that predicts x0 instead of the noise: every sampler (diffusers' DDPM with
    prediction_type sample, our DDIM step, the hybrid) returns N(mu, s^2) again, and each step
    equals the epsilon model's step (x0 and eps determine each other at a given x_t)."""
    cfg = DiffusionConfig(clip_sample=False, prediction_type="sample")
    steps = {"ddpm": None, "ddim": 20, "hybrid": 20}[name]
    s, ref = make_sampler(name, cfg, steps=steps), make_sampler(name, UNCLIPPED, steps=steps)
    acp = make_noise_scheduler(cfg).alphas_cumprod
    g, g_ref = torch.Generator().manual_seed(0), torch.Generator().manual_seed(0)
    x = torch.randn(4000, 1, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    x_ref = x.clone()
    for t in s.timesteps:
        x = s.step(exact_x0(x, t, acp), t, x, g)
        x_ref = ref.step(exact_eps(x_ref, t, acp), t, x_ref, g_ref)
    torch.testing.assert_close(x, x_ref, rtol=1e-6, atol=1e-6)
    assert abs(float(x.mean()) - MU) < 0.03 and abs(float(x.std()) / S - 1) < 0.1
    # and it is diffusers' DDIM step with prediction_type sample
    if name == "ddim":
        d = diffusers_ddim(cfg)
        d.set_timesteps(20)
        xt = torch.randn(16, 1, dtype=torch.float64)
        t, prev = 999, 949
        ours = ddim_step(acp, exact_x0(xt, t, acp), t, prev, xt, None, "sample")
        theirs = d.step(exact_x0(xt, t, acp), t, xt, return_dict=False)[0]
        torch.testing.assert_close(ours, theirs)
