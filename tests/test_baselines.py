"""The three baselines (constant velocity, LSTM-VAE, CXA transformer): the model contract,
shapes, exact constant-velocity paths, an empty checkpoint, overfitting, determinism,
scheduled sampling, the causal decoder, the LSTM's size, and clear errors."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

from egonav_model.baselines import LSTMVAE, ConstantVelocity, CXATransformer
from egonav_model.baselines.cxa import interpolation_matrix
from egonav_model.checkpoint import load_checkpoint, load_into, save_checkpoint
from egonav_model.config import ModelConfig, model_config
from egonav_model.errors import ConfigError, ShapeError
from egonav_model.models import TrajectoryModel, build_model
from egonav_model.normalize import Normalizer

CPU = torch.device("cpu")
CLASSES = {"cv": ConstantVelocity, "lstm": LSTMVAE, "cxa": CXATransformer}


@pytest.fixture(autouse=True)
def _one_thread() -> Iterator[None]:
    """Small models run faster (and reproducibly) on one thread, on a busy machine too."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def inputs(cfg: ModelConfig, b: int = 3, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    target = torch.randn(b, cfg.future_steps, cfg.target_channels, generator=g)
    past = torch.randn(b, cfg.past_steps, cfg.state_dim, generator=g)
    latent = torch.randn(b, cfg.latent_dim, generator=g) if cfg.use_panorama else None
    return target, past, latent


def windows(cfg: ModelConfig, b: int = 8, seed: int = 0):
    """b windows in normalised units: a straight past at a random zero-mean velocity, a future
    that bends by an acceleration read from the latent, and per-window orientations."""
    g = torch.Generator().manual_seed(seed)
    p, f = cfg.past_steps, cfg.future_steps
    latent = torch.randn(b, cfg.latent_dim, generator=g)
    velocity = 0.02 * torch.randn(b, 1, 3, generator=g)
    accel = 2e-4 * latent[:, None, :3]
    t = torch.arange(-p + 1, f + 1, dtype=torch.float32)[None, :, None]
    pos = velocity * t + 0.5 * accel * t.clamp(min=0) ** 2
    rot = 0.5 * torch.randn(b, 1, 6, generator=g) + 1e-3 * t * torch.randn(b, 1, 6, generator=g)
    states = torch.cat([pos, rot], dim=-1)
    return states[:, p:], states[:, :p], latent


# --- the contract ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(CLASSES))
def test_each_baseline_is_a_trajectory_model_of_its_shapes(name: str) -> None:
    cfg = model_config(name, "tiny")
    model = build_model(cfg).eval()
    assert type(model) is CLASSES[name] and isinstance(model, TrajectoryModel)
    assert model.samplers == ("direct",) and model.config is cfg
    assert (model.trainable, model.stochastic) == {
        "cv": (False, False),
        "lstm": (True, True),
        "cxa": (True, False),
    }[name]
    target, past, latent = inputs(cfg)
    out = model.sample(past, latent, n_samples=4, sampler="direct")
    assert out.shape == (3, 4, 100, 9) and torch.isfinite(out).all()
    torch.testing.assert_close(model.sample(past, latent, 4), out)  # '' is the default
    draws = model.draw(3, torch.Generator().manual_seed(0), CPU, 0.0)
    assert all(d.shape[0] == 3 for d in draws)
    loss = model.loss(target, past, latent, draws=draws)
    assert loss.shape == () and torch.isfinite(loss)
    assert loss.requires_grad == model.trainable


@pytest.mark.parametrize("name", ["lstm", "cxa"])
def test_the_learned_baselines_see_the_latent_and_build_without_the_panorama(name: str) -> None:
    cfg = model_config(name, "tiny")
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    _, past, latent = inputs(cfg)
    assert latent is not None
    base = model.sample(past, latent, 1)
    assert not torch.allclose(base, model.sample(past, latent + 1, 1), atol=1e-5)
    blind = build_model(cfg.override({"use_panorama": False})).eval()
    assert blind.sample(past, None, 2).shape == (3, 2, 100, 9)
    assert blind.stochastic is False


# --- constant velocity ----------------------------------------------------------------------


def normaliser() -> Normalizer:
    """A per-channel affine map with offsets and scales far from the identity."""
    return Normalizer("standard", tuple(range(-4, 5)), (0.3, 2.0, 5.0, 0.7, 1.1, 9.0, 0.2, 3, 4))


def test_constant_velocity_continues_a_straight_path_exactly_in_metres() -> None:
    cfg = model_config("cv", "tiny")
    model = build_model(cfg)
    t = np.arange(-cfg.past_steps + 1, cfg.future_steps + 1, dtype=np.float64)[:, None]
    velocity_m = np.array([[1.2, -0.4, 0.05]]) * cfg.dt_s
    rotation = np.array([[0.6, 0.8, 0.0, -0.8, 0.6, 0.0]])  # ortho6d of a 53 degree yaw
    states = np.concatenate([velocity_m * t, rotation.repeat(len(t), 0)], axis=1)
    norm = normaliser()
    past = torch.from_numpy(norm.normalize(states[None, : cfg.past_steps])).double()
    out = model.sample(past, None, n_samples=2)
    assert out.shape == (1, 2, 100, 9) and out.dtype == torch.float64
    np.testing.assert_allclose(
        norm.denormalize(out[0].numpy()), np.stack([states[cfg.past_steps :]] * 2), atol=1e-9
    )


def test_constant_velocity_does_not_follow_a_curve_but_its_tangent() -> None:
    cfg = model_config("cv", "tiny")
    dt, radius, speed = cfg.dt_s, 3.0, 1.5  # m, m/s: a 3 m circle walked at 1.5 m/s
    angle = speed / radius * dt * np.arange(-cfg.past_steps + 1, cfg.future_steps + 1)
    pos = radius * np.stack([np.sin(angle), 1 - np.cos(angle), 0 * angle], axis=1)
    c, s, zero = np.cos(angle), np.sin(angle), 0 * angle
    rot = np.stack([c, s, zero, -s, c, zero], axis=1)  # ortho6d of the heading: yaw = angle
    states = np.concatenate([pos, rot], axis=1)
    norm = normaliser()
    past = torch.from_numpy(norm.normalize(states[None, : cfg.past_steps]))
    pred = norm.denormalize(build_model(cfg).sample(past, None, 1)[0, 0].numpy())
    last, step = pos[cfg.past_steps - 1], pos[cfg.past_steps - 1] - pos[cfg.past_steps - 2]
    i = np.arange(1, cfg.future_steps + 1)[:, None]
    np.testing.assert_allclose(pred[:, :3], last + i * step, atol=1e-9)
    np.testing.assert_allclose(pred[:, 3:], states[[cfg.past_steps - 1] * 100, 3:], atol=1e-9)
    miss_m = np.linalg.norm(pred[-1, :3] - pos[-1])
    assert miss_m > 1.0  # 5 s on the circle end > 1 m off the tangent


def test_constant_velocity_needs_two_past_steps_and_fits_nothing() -> None:
    with pytest.raises(ConfigError, match="needs past_steps >= 2.*got past_steps=1"):
        ConstantVelocity(model_config("cv", "tiny").replace(past_steps=1))
    cfg = model_config("cv", "tiny")
    model = build_model(cfg)
    target, past, _ = inputs(cfg)
    assert list(model.parameters()) == [] and model.draw(3, None, CPU) == ()
    loss = model.loss(target, past)
    assert loss.item() == 0.0 and not loss.requires_grad


def test_constant_velocity_round_trips_an_empty_checkpoint(tmp_path: Path) -> None:
    cfg = model_config("cv", "tiny")
    model = build_model(cfg)
    assert dict(model.state_dict()) == {}
    path = save_checkpoint(tmp_path / "cv", kind="cv", config=cfg, model=model.state_dict())
    ck = load_checkpoint(path, expected_config=cfg, kind="cv")
    assert ck.model == {} and ck.ema is None and ck.config == cfg
    again = build_model(ck.config)
    load_into(again, ck.model)
    _, past, _ = inputs(cfg)
    torch.testing.assert_close(again.sample(past, None, 1), model.sample(past, None, 1))


# --- learning -------------------------------------------------------------------------------


@pytest.mark.parametrize(("name", "steps"), [("lstm", 80), ("cxa", 60)])
def test_the_learned_baselines_overfit_eight_windows(name: str, steps: int) -> None:
    """The free-running loss (no teacher forcing) drops at least 10x. A model that ignored its
    past and latent could at best output the 8 windows' mean future, whose loss (0.22 Smooth
    L1, 0.47 L2 here) is about where a fresh model starts; one whose gradients did not reach
    its weights, or whose rollout did not feed back its predictions, stays at the start."""
    torch.manual_seed(0)
    cfg = model_config(name, "tiny")
    model = build_model(cfg)
    target, past, latent = windows(cfg)
    gen = torch.Generator().manual_seed(1)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)

    def free_running() -> float:
        model.eval()
        with torch.no_grad():
            loss = model.loss(target, past, latent, draws=model.draw(8, gen, CPU, 1.0))
        model.train()
        return loss.item()

    start = free_running()
    for step in range(steps):
        progress = min(1.0, 2 * step / steps)  # teacher forcing off for the second half
        loss = model.loss(target, past, latent, draws=model.draw(8, gen, CPU, progress))
        opt.zero_grad()
        loss.backward()
        opt.step()
    end = free_running()
    assert end < start / 10, (start, end)


def test_scheduled_sampling_feeds_the_truth_at_the_scheduled_share() -> None:
    cfg = model_config("lstm", "tiny")
    model = build_model(cfg)
    assert cfg.lstm.teacher_forcing == 0.5
    gen = torch.Generator().manual_seed(0)
    for progress in (0.0, 0.3, 0.8, 1.0):
        (mask,) = model.draw(2000, gen, CPU, progress)
        assert mask.shape == (2000, 100) and mask.dtype == torch.bool
        assert mask.float().mean().item() == pytest.approx(0.5 * (1 - progress), abs=0.005)
    with pytest.raises(ConfigError, match="progress must be in"):
        model.draw(2, gen, CPU, 1.5)
    target, past, latent = windows(cfg, b=3)
    every, none = torch.ones(3, 100, dtype=torch.bool), torch.zeros(3, 100, dtype=torch.bool)
    with torch.no_grad():
        forced = model.loss(target, past, latent, draws=(every,))
        free = model.loss(target, past, latent, draws=(none,))
    assert forced.item() < free.item() / 2  # fed the truth, each step is only one step off


def test_the_lstm_decoder_steps_exactly_as_an_lstm_cell() -> None:
    cfg = model_config("lstm", "tiny")
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    _, past, latent = inputs(cfg)
    assert latent is not None
    with torch.no_grad():
        got = model(past, latent)
        h, c = model.encode(past)
        state, want = past[:, -1], []
        for _ in range(cfg.future_steps):
            h, c = model.cell(torch.cat([state, model.encode(past)[0], latent], -1), (h, c))
            state = state + model.head(h)
            want.append(state)
    torch.testing.assert_close(got, torch.stack(want, 1), atol=1e-5, rtol=1e-5)


def test_the_lstm_at_the_cpu_size_has_under_a_million_parameters() -> None:
    for size in ("cpu", "paper"):
        model = build_model(model_config("lstm", size))
        assert sum(p.numel() for p in model.parameters()) < 1_000_000


# --- determinism ----------------------------------------------------------------------------


def test_the_lstm_samples_differ_only_through_the_latent_posterior() -> None:
    cfg = model_config("lstm", "tiny")
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    _, past, latent = inputs(cfg)
    assert latent is not None
    plain = model.sample(past, latent, 5, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(plain, plain[:, :1].expand_as(plain))  # one future, repeated
    torch.testing.assert_close(model.sample(past, latent, 5), plain)
    std = torch.full_like(latent, 0.5)
    a = model.sample(past, latent, 5, generator=torch.Generator().manual_seed(1), latent_std=std)
    b = model.sample(past, latent, 5, generator=torch.Generator().manual_seed(1), latent_std=std)
    c = model.sample(past, latent, 5, generator=torch.Generator().manual_seed(2), latent_std=std)
    torch.testing.assert_close(a, b)
    assert not torch.allclose(a, c)
    spread = (a - a.mean(1, keepdim=True)).abs().amax(dim=(2, 3))  # (B, n)
    assert (spread > 1e-4).all()  # every sample its own future
    with pytest.raises(ShapeError, match=r"latent_std has shape \(3, 7\)"):
        model.sample(past, latent, 2, latent_std=std[:, :7])
    fixed = build_model(cfg.override({"lstm": {"latent_samples": False}})).eval()
    assert fixed.stochastic is False
    out = fixed.sample(past, latent, 3, latent_std=std)
    torch.testing.assert_close(out, out[:, :1].expand_as(out))


def test_the_cxa_transformer_is_deterministic_in_eval_and_drops_out_in_training() -> None:
    cfg = model_config("cxa", "tiny")
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    _, past, latent = inputs(cfg)
    first = model.sample(past, latent, 4, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(first, first[:, :1].expand_as(first))
    torch.testing.assert_close(model.sample(past, latent, 4), first)
    model.train()
    with torch.no_grad():
        assert not torch.allclose(model(past, latent), model(past, latent))


# --- the CXA decoder ------------------------------------------------------------------------


def test_the_cxa_decoder_is_causal() -> None:
    cfg = model_config("cxa", "tiny")
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    _, past, latent = inputs(cfg)
    with torch.no_grad():
        memory = model.encode(past, latent)
        tokens = torch.randn(3, 6, 9)
        base = model.next_states(tokens, memory)
        changed = tokens.clone()
        changed[:, 4] += 1.0
        out = model.next_states(changed, memory)
    torch.testing.assert_close(out[:, :4], base[:, :4])
    assert not torch.allclose(out[:, 4:], base[:, 4:])


def test_the_cxa_decoder_run_a_token_at_a_time_equals_the_whole_sequence_again() -> None:
    # `decode` keeps each layer's keys; running the whole sequence through `next_states` at
    # every step is the plain form. A cache with the wrong positions, a token's own key left
    # out or a lost residual would each tell them apart.
    cfg = model_config("cxa", "tiny").override({"cxa": {"decoder_layers": 2}})
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    _, past, latent = inputs(cfg)
    with torch.no_grad():
        model.head.weight.mul_(20.0)  # tokens that move, so that feeding back matters
        memory = model.encode(past, latent)
        tokens = past[:, -1:]
        for _ in range(cfg.future_steps // cfg.cxa.token_stride):
            tokens = torch.cat([tokens, model.next_states(tokens, memory)[:, -1:]], dim=1)
        fast = model.decode(past[:, -1], memory)
    assert (tokens[:, 2:] - tokens[:, 1:-1]).abs().mean() > 0.05
    torch.testing.assert_close(fast, tokens[:, 1:], rtol=1e-5, atol=1e-5)


def test_cxa_tokens_are_interpolated_from_the_current_state() -> None:
    torch.testing.assert_close(
        interpolation_matrix(4, 2),
        torch.tensor([[0.5, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.5, 0.5], [0.0, 0.0, 1.0]]),
    )
    cfg = model_config("cxa", "tiny")
    stride = cfg.cxa.token_stride
    torch.manual_seed(0)
    model = build_model(cfg).eval()
    _, past, latent = inputs(cfg)
    with torch.no_grad():
        future = model(past, latent)
        tokens = model.decode(past[:, -1], model.encode(past, latent))
    assert tokens.shape == (3, cfg.future_steps // stride, 9)
    torch.testing.assert_close(future[:, stride - 1 :: stride], tokens)
    w = 1 / stride
    torch.testing.assert_close(future[:, 0], (1 - w) * past[:, -1] + w * tokens[:, 0])
    pos = model._pose_tokens(past)
    assert pos.shape[1] == 10 and torch.equal(pos[:, -1], past[:, -1])


# --- errors ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(CLASSES))
def test_bad_requests_and_shapes_are_refused_clearly(name: str) -> None:
    cfg = model_config(name, "tiny")
    model = build_model(cfg)
    target, past, latent = inputs(cfg)
    with pytest.raises(ConfigError, match=r"unknown sampler 'hybrid'.*samplers are direct"):
        model.sample(past, latent, sampler="hybrid")
    with pytest.raises(ConfigError, match="unknown sampler option.*guidance_scale, steps"):
        model.sample(past, latent, steps=20, guidance_scale=2.0)
    assert model.sample(past, latent, 1, steps=None).shape == (3, 1, 100, 9)  # unset: fine
    with pytest.raises(ConfigError, match="n_samples must be a positive integer, got 0"):
        model.sample(past, latent, 0)
    with pytest.raises(ShapeError, match=r"past has shape \(3, 50, 9\), the model expects"):
        model.sample(past[:, :50], latent)
    with pytest.raises(ShapeError, match=r"past has shape \(3, 100, 8\)"):
        model.loss(target, past[..., :8], latent)
    with pytest.raises(ShapeError, match=r"target has shape \(3, 99, 9\)"):
        model.loss(target[:, :99], past, latent)
    if cfg.use_panorama:
        assert latent is not None
        with pytest.raises(ShapeError, match="conditioned on the panorama; pass latent"):
            model.sample(past, None)
        with pytest.raises(ShapeError, match=r"latent has shape \(3, 63\)"):
            model.loss(target, past, latent[:, :63])


def test_a_stride_that_does_not_divide_the_horizons_is_refused() -> None:
    with pytest.raises(ConfigError, match="not a multiple of cxa.token_stride=7"):
        model_config("cxa", "tiny").override({"cxa": {"token_stride": 7}})
