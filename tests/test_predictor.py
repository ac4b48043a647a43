"""The predictor: frames in and out (E of the last past pose, back to W), its VAE found with
the checkpoint, one-line refusals, and the streaming buffer's resampling."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from egonav_data import DatasetReader
from egonav_model.errors import CheckpointError, ShapeError
from egonav_model.predictor import Predictor, StreamingPredictor
from egonav_model.targets import encode_future
from egonav_model.train import TrainRequest, train
from egonav_model.windows import Windows, WindowSpec

from .conftest import SHORT_TOML


@pytest.fixture(scope="module")
def run(split_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("predrun")
    toml = folder / "short.toml"
    toml.write_text(SHORT_TOML)
    from egonav_model.config import load_config

    req = TrainRequest(
        (str(split_dataset),), str(folder / "run"), load_config(toml), max_steps=2, vae_steps=2
    )
    train(req)
    return folder / "run"


def _window(split_dataset: Path, t: int = 40) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r = DatasetReader(split_dataset)
    f = r.frames("test")
    return (
        f["position_m"][t - 19 : t + 1],
        f["orientation_xyzw"][t - 19 : t + 1],
        np.array(r.panorama("test", t)),
    )


def test_outputs_are_the_models_states_taken_back_to_the_world(
    run: Path, split_dataset: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With the sampler replaced by the truth (normalised), the predictor must give back the
    true future poses in W: this pins E(t), the normalisation and ortho6d -> quaternion."""
    p = Predictor.from_checkpoint(run)
    w = Windows([DatasetReader(split_dataset)], WindowSpec(20, 20, 20.0), "test")
    item = w[3]
    t = int(item["frame_index"])
    f = DatasetReader(split_dataset).frames("test")
    enc = encode_future(item["future"], item["past"], p.normalizers, p.config)
    truth = torch.from_numpy(enc.astype(np.float32))

    def fake_sample(past, latent, n_samples, sampler, **kw):  # (B, n, F, C)
        c = p.config.target_channels
        out = torch.zeros(past.shape[0], n_samples, 20, c)
        out[..., :9] = truth
        return out

    monkeypatch.setattr(p.model, "sample", fake_sample)
    pano = np.array(DatasetReader(split_dataset).panorama("test", t))
    out = p.predict(f["position_m"][t - 19 : t + 1], f["orientation_xyzw"][t - 19 : t + 1], pano, 4)
    assert out.position_m.shape == (4, 20, 3) and out.ego_states.shape == (4, 20, 9)
    np.testing.assert_allclose(out.position_m[2], f["position_m"][t + 1 : t + 21], atol=1e-4)
    rel = Rotation.from_quat(out.orientation_xyzw[1]).inv() * Rotation.from_quat(
        f["orientation_xyzw"][t + 1 : t + 21]
    )
    assert np.degrees(rel.magnitude()).max() < 0.05
    np.testing.assert_allclose(out.ego_states[0], item["future"], atol=1e-4)
    np.testing.assert_allclose(out.t_world_ego[:3, 3], f["position_m"][t])


def test_a_run_folder_and_a_file_load_with_their_vae(run: Path, split_dataset: Path) -> None:
    pos, quat, pano = _window(split_dataset)
    a = Predictor.from_checkpoint(run)
    b = Predictor.from_checkpoint(run / "model" / "best.safetensors")
    pa_ = a.predict(pos, quat, pano, n_samples=3, seed=1)
    pb = b.predict(pos, quat, pano, n_samples=3, seed=1)
    np.testing.assert_array_equal(pa_.position_m, pb.position_m)
    assert np.isfinite(pa_.position_m).all() and pa_.latents is not None
    out = a.predict(pos, quat, pano, n_samples=2, sampler="ddim", steps=5, decode_panoramas=True)
    assert out.panoramas is not None and out.panoramas.shape == (2, 20, 5, 180, 360)
    assert out.panoramas.dtype == np.uint8 and out.panoramas[..., 4, :, :].max() <= 7


def test_bad_checkpoints_and_inputs_are_one_clear_error(
    run: Path, split_dataset: Path, tmp_path: Path
) -> None:
    pos, quat, pano = _window(split_dataset)
    bad = tmp_path / "cut.safetensors"
    bad.write_bytes((run / "model" / "best.safetensors").read_bytes()[:5000])
    with pytest.raises(CheckpointError, match="cut.safetensors"):
        Predictor.from_checkpoint(bad)
    lone = tmp_path / "lone" / "model"
    lone.mkdir(parents=True)
    shutil.copy(run / "model" / "best.safetensors", lone / "best.safetensors")
    moved = tmp_path / "moved_run"
    shutil.move(run / "vae", moved)  # the VAE is nowhere the checkpoint knows
    try:
        with pytest.raises(CheckpointError, match="needs the VAE it was trained with"):
            Predictor.from_checkpoint(lone / "best.safetensors")
        p = Predictor.from_checkpoint(lone / "best.safetensors", vae=moved / "best.safetensors")
    finally:
        shutil.move(moved, run / "vae")
    with pytest.raises(ShapeError, match=r"must be \(20, 3\) and \(20, 4\)"):
        p.predict(pos[:10], quat[:10], pano)
    with pytest.raises(ShapeError, match="needs the panorama"):
        p.predict(pos, quat, None)
    with pytest.raises(ShapeError, match="uint8"):
        p.predict(pos, quat, pano.astype(np.float32))
    nan = pos.copy()
    nan[3, 0] = np.nan
    with pytest.raises(ShapeError, match="NaN"):
        p.predict(nan, quat, pano)
    # what reached numpy, scipy or torch as a raw error before: one line that names it
    from egonav_model.errors import ConfigError

    with pytest.raises(ShapeError, match="several windows go to predict_batch"):
        p.predict(np.stack([pos, pos]), np.stack([quat, quat]), pano)
    with pytest.raises(ShapeError, match="zero quaternion"):
        p.predict(pos, np.zeros_like(quat), pano)
    with pytest.raises(ShapeError, match=r"\(2, 5, 180, 360\) uint8 \(R, G, B, D, S, one a"):
        p.predict_batch(np.stack([pos, pos]), np.stack([quat, quat]), pano[None])
    with pytest.raises(ShapeError, match=r"must be \(B, 20, 3\) and \(B, 20, 4\)"):
        p.predict_batch(np.stack([pos, pos]), quat[None], np.stack([pano, pano]))
    for n in (0, -1, 2.5, True):
        with pytest.raises(ConfigError, match=f"n_samples must be a whole number.*{n!r}"):
            p.predict(pos, quat, pano, n_samples=n)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="guidance_scale must be a finite number"):
        p.predict(pos, quat, pano, guidance_scale="x")  # type: ignore[arg-type]
    for k in (1000, -1, 2.5, True):
        with pytest.raises(ConfigError, match=f"ddpm_steps must be a whole number 0..999.*{k!r}"):
            p.predict(pos, quat, pano, sampler="hybrid", ddpm_steps=k)  # type: ignore[arg-type]
    # the last valid hybrid: one DDIM step 999 -> 998, then DDPM 998 .. 0
    edge = p.predict(pos, quat, pano, n_samples=1, sampler="hybrid", steps=1, ddpm_steps=999)
    assert np.isfinite(edge.position_m).all()
    with pytest.raises(ConfigError, match="unknown device 'gpu'"):
        Predictor.from_checkpoint(run, device="gpu")
    with pytest.raises(CheckpointError, match="VAE .*nope does not exist"):
        Predictor.from_checkpoint(run, vae=tmp_path / "nope")
    readme = tmp_path / "README.md"
    readme.write_text("# not a checkpoint\n" * 40)
    with pytest.raises(CheckpointError, match="README.md is not a checkpoint"):
        Predictor.from_checkpoint(readme)


def test_streaming_resamples_live_poses_onto_the_models_grid(
    run: Path, split_dataset: Path
) -> None:
    p = Predictor.from_checkpoint(run)
    f = DatasetReader(split_dataset).frames("test")
    t = 60
    s = StreamingPredictor(p)
    assert not s.ready()
    # poses at 100 Hz, between the 20 Hz frames: linear in position, slerp in rotation
    t_ns, pos, quat = f["t_ns"], f["position_m"], f["orientation_xyzw"]
    fine = np.arange(t_ns[0], t_ns[t] + 1, 10_000_000)
    from scipy.spatial.transform import Slerp

    fine_pos = np.stack([np.interp(fine, t_ns, pos[:, k]) for k in range(3)], 1)
    fine_rot = Slerp(t_ns, Rotation.from_quat(quat))(fine).as_quat()
    for k in range(len(fine)):
        s.add_pose(int(fine[k]), fine_pos[k], fine_rot[k])
    with pytest.raises(ShapeError, match="no panorama"):
        s.predict()
    pano = np.array(DatasetReader(split_dataset).panorama("test", t))
    s.add_panorama(int(t_ns[t]), pano)
    got = s.predict(seed=3, n_samples=2)
    want = p.predict(pos[t - 19 : t + 1], quat[t - 19 : t + 1], pano, n_samples=2, seed=3)
    np.testing.assert_allclose(got.position_m, want.position_m, atol=1e-4)
    with pytest.raises(ShapeError, match="before the oldest pose kept"):
        s.predict(int(t_ns[0]) + 500_000_000)  # the buffer has let those poses go
    s.add_pose(int(fine[-1]) + 400_000_000, fine_pos[-1], fine_rot[-1])  # a 0.4 s gap
    with pytest.raises(ShapeError, match="0.40 s gap"):
        s.predict()
    with pytest.raises(ShapeError, match="time order"):
        s.add_pose(int(fine[0]), fine_pos[0], fine_rot[0])
    # bad input is refused where it comes in, and the stream goes on
    s = StreamingPredictor(p)
    for k in range(len(fine)):
        s.add_pose(int(fine[k]), fine_pos[k], fine_rot[k])
    with pytest.raises(ShapeError, match=r"position_m \(3,\) and orientation_xyzw \(4,\)"):
        s.add_pose(int(fine[-1]) + 1, [1.0, 2.0], [0, 0, 0, 1])
    with pytest.raises(ShapeError, match="unit quaternion"):
        s.add_pose(int(fine[-1]) + 1, fine_pos[-1], [0, 0, 0, 0])
    for wrong in (pano.astype(np.float32) / 255, pano.astype(np.int64), pano.transpose(1, 2, 0)):
        with pytest.raises(ShapeError, match=r"must be \(5, 180, 360\) uint8"):
            s.add_panorama(int(t_ns[t]), wrong)
    with pytest.raises(ShapeError, match="after the newest pose"):
        s.predict(int(fine[-1]) + 1)
    s.add_panorama(int(t_ns[t]) - 1_500_000_000, pano)  # from 1.5 s before: elsewhere
    assert not s.ready()
    with pytest.raises(ShapeError, match="1.50 s old"):
        s.predict()
    s.add_panorama(int(t_ns[t]), pano)
    assert s.ready()
    np.testing.assert_allclose(s.predict(seed=3, n_samples=2).position_m, want.position_m,
                               atol=1e-4)  # fmt: skip
    with pytest.raises(ShapeError, match="before the oldest pose kept"):
        s.predict(int(fine[0]) - 10**9)
    # no limit on the panorama's age: None or inf
    for no_limit in (None, float("inf")):
        old = StreamingPredictor(p, max_panorama_age_s=no_limit)
        for k in range(len(fine)):
            old.add_pose(int(fine[k]), fine_pos[k], fine_rot[k])
        old.add_panorama(int(t_ns[t]) - 1_500_000_000, pano)
        assert old.ready()
    # history too short: how long to wait
    young = StreamingPredictor(p)
    for k in range(40):  # 0.4 s of 100 Hz poses
        young.add_pose(int(fine[k]), fine_pos[k], fine_rot[k])
    with pytest.raises(ShapeError, match=r"needs 0.95 s before it: wait 0.56 s more"):
        young.predict()


def test_the_predictor_samples_with_the_ema_weights(run: Path) -> None:
    """The predictor loads the checkpoint's EMA weights (the averaged ones sampling needs),
    not the raw optimiser weights; `ema=False` takes the raw ones. After a couple of steps
    the two differ, so loading the wrong set fails here."""
    from egonav_model.checkpoint import load_checkpoint

    ck = load_checkpoint(run / "model" / "best.safetensors")
    assert ck.ema is not None
    differ = [k for k in ck.model if not torch.equal(ck.model[k], ck.ema[k])]
    assert differ, "EMA and raw weights are the same: the test would prove nothing"
    for use_ema, want in ((True, ck.ema), (False, ck.model)):
        got = Predictor.from_checkpoint(run, ema=use_ema).model.state_dict()
        for k in differ:
            torch.testing.assert_close(got[k], want[k], rtol=0, atol=0)
