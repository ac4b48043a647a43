"""`diffusion.state_target`: the future as offsets from constant velocity, encoded for the
model and decoded back to E(t) by the predictor, exactly."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from egonav_data import DatasetReader
from egonav_model.config import load_config
from egonav_model.errors import CheckpointError, ConfigError
from egonav_model.normalize import Normalizer
from egonav_model.predictor import Predictor
from egonav_model.targets import (
    constant_velocity,
    decode_future,
    encode_future,
    future_normalizer,
    offsets,
)
from egonav_model.train import TrainRequest, train
from egonav_model.windows import Windows, WindowSpec

from .conftest import SHORT_TOML

OFFSET_TOML = SHORT_TOML.replace("[train]", '[diffusion]\nstate_target = "cv_offset"\n[train]')


def _walk(steps: int, speed: float, sway: float, rate: float = 20.0) -> np.ndarray:
    """(steps, 9) states: along +x at `speed`, swaying in y at 2 Hz, ending at the origin."""
    i = np.arange(steps, dtype=np.float64) - (steps - 1)
    out = np.zeros((steps, 9))
    out[:, 0] = speed * i / rate
    out[:, 1] = sway * np.sin(2 * np.pi * 2.0 * i / rate)
    out[:, 3], out[:, 7] = 1.0, 1.0  # ortho6d of the identity
    return out


def test_the_continued_velocity_is_the_mean_over_a_stride_pair() -> None:
    """A walk at 1.2 m/s swaying 3 cm at 2 Hz: the 10-step (0.5 s) mean velocity continues
    it straight at its pace; the last step alone (what a wrong span would take) is off by the
    sway's speed, 0.38 m/s sideways, 1.9 m at 5 s."""
    cfg = load_config("cpu")
    assert cfg.diffusion.state_target == "cv_offset" and cfg.diffusion.offset_norm == "step"
    assert load_config("paper").diffusion.state_target == "states"
    assert load_config("ethucy").diffusion.state_target == "states"
    assert cfg.cv_velocity_steps == 10
    past = _walk(100, 1.2, 0.03)
    cv = constant_velocity(past, 100, cfg.cv_velocity_steps)
    np.testing.assert_allclose(cv[-1], [1.2 * 5.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(cv[:, 0], 1.2 * np.arange(1, 101) / 20.0, atol=1e-9)
    one_step = constant_velocity(past, 100, 1)
    assert abs(one_step[-1, 1]) > 1.5


@pytest.mark.parametrize("by", ["channel", "step"])
def test_offsets_of_a_steady_walk_are_zero_and_round_trip(by: str) -> None:
    rng = np.random.default_rng(0)
    cfg = load_config("cpu").override(
        {"diffusion": {"state_target": "cv_offset", "offset_norm": by}}
    )
    walk = _walk(200, 1.3, 0.0)
    walk[:, :3] -= walk[99, :3]  # E(t): the 100th state at the origin
    past, future = walk[:100], walk[100:]
    off = offsets(future, past, cfg)
    np.testing.assert_allclose(off[:, :3], 0.0, atol=1e-12)
    np.testing.assert_array_equal(off[:, 3:], future[:, 3:])  # orientation as it is

    # any future, through a fitted normaliser and back, with the samples' broadcast past
    pasts = rng.normal(size=(4, 100, 9))
    futures = rng.normal(size=(4, 100, 9))
    future = future_normalizer(futures, pasts, cfg, "minmax")
    assert future is not None and future.channels == (900 if by == "step" else 9)
    norms = {
        "state": Normalizer.fit(np.concatenate([pasts, futures], 1), "minmax"),
        "future": future,
    }
    enc = encode_future(futures, pasts, norms, cfg)
    assert np.abs(enc).max() <= 1.0 + 1e-9  # the offsets' own range maps to the box
    if by == "step":  # every step's range fills the box, the first step's as the last's
        assert np.isclose(np.abs(enc[:, 0, :3]).max(axis=0), 1.0).any()
        assert np.allclose(enc[:, :, :3].max(axis=0), 1.0) and np.allclose(
            enc[:, :, :3].min(axis=0), -1.0
        )
    samples = np.repeat(enc[:, None], 3, axis=1)  # (B, n, F, S)
    back = decode_future(samples, pasts[:, None], norms, cfg)
    np.testing.assert_allclose(back, np.repeat(futures[:, None], 3, axis=1), atol=1e-9)
    # the states target ignores the past and the future normaliser
    plain = load_config("cpu").override({"diffusion": {"state_target": "states"}})
    np.testing.assert_allclose(
        decode_future(encode_future(futures, pasts, norms, plain), pasts, norms, plain), futures
    )


def test_the_config_refuses_a_bad_target() -> None:
    with pytest.raises(ConfigError, match="state_target"):
        load_config("cpu").override({"diffusion": {"state_target": "velocity"}})
    with pytest.raises(ConfigError, match="past_steps >= 2"):
        load_config("tiny").override({"past_steps": 1, "diffusion": {"state_target": "cv_offset"}})
    with pytest.raises(ConfigError, match="cv_velocity_s"):
        load_config("cpu").override({"diffusion": {"cv_velocity_s": 0.0}})


@pytest.fixture(scope="module")
def offset_run(split_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("offsetrun")
    toml = folder / "offset.toml"
    toml.write_text(OFFSET_TOML)
    req = TrainRequest(
        (str(split_dataset),), str(folder / "run"), load_config(toml), max_steps=2, vae_steps=2
    )
    train(req)
    return folder / "run"


def test_a_cv_offset_run_decodes_its_samples_back_to_the_truth(
    offset_run: Path, split_dataset: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The sampler replaced by the truth's encoding: the predictor must give back the true
    future, so it adds constant velocity back from the past in metres (not normalised)."""
    p = Predictor.from_checkpoint(offset_run)
    assert set(p.normalizers) == {"state", "latent", "future"}
    reader = DatasetReader(split_dataset)
    w = Windows([reader], WindowSpec(20, 20, 20.0), "test")
    item = w[3]
    t = int(item["frame_index"])
    enc = encode_future(item["future"], item["past"], p.normalizers, p.config)
    # the offsets are not the states: a predictor that decoded with the state normaliser fails
    assert not np.allclose(p.normalizers["state"].denormalize(enc), item["future"], atol=0.01)

    def fake_sample(past, latent, n_samples, sampler, **kw):  # (B, n, F, C)
        out = torch.zeros(past.shape[0], n_samples, 20, p.config.target_channels)
        out[..., :9] = torch.from_numpy(enc.astype(np.float32))
        return out

    monkeypatch.setattr(p.model, "sample", fake_sample)
    f = reader.frames("test")
    pano = np.array(reader.panorama("test", t))
    out = p.predict(f["position_m"][t - 19 : t + 1], f["orientation_xyzw"][t - 19 : t + 1], pano, 2)
    np.testing.assert_allclose(out.ego_states[1], item["future"], atol=1e-4)
    np.testing.assert_allclose(out.position_m[0], f["position_m"][t + 1 : t + 21], atol=1e-4)


def test_a_cv_offset_checkpoint_without_its_normaliser_is_refused(
    offset_run: Path, tmp_path: Path
) -> None:
    from egonav_model.checkpoint import load_checkpoint, save_checkpoint

    src = sorted((offset_run / "model").glob("*.safetensors"))[-1]
    ck = load_checkpoint(src)
    norms = {k: v for k, v in ck.normalizers.items() if k != "future"}
    dst = tmp_path / "model" / src.name
    dst.parent.mkdir()
    save_checkpoint(
        dst, kind=ck.kind, config=ck.config, model=ck.model, ema=ck.ema,
        ema_updates=ck.ema_updates, normalizers=norms, step=ck.step, extra=ck.extra,
    )  # fmt: skip
    with pytest.raises(CheckpointError, match="no normalisers"):
        Predictor.from_checkpoint(dst, vae=str(offset_run))
