"""Windows of SPEC §5: states in E(t), never across a segment or track, rates and horizons
from the config, splits by recording, clear refusals."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from egonav_data import DatasetReader, ego_frame
from egonav_model.ego import to_ego_states
from egonav_model.errors import ConfigError
from egonav_model.windows import (
    LatentCache,
    RecordingKey,
    WindowError,
    Windows,
    WindowSpec,
    assign_splits,
    augment_states,
    mirror_panoramas,
    mirror_windows,
)

MIRROR = np.array([1, -1, 1, 1, -1, 1, -1, 1, -1], np.float32)


class FakeReader:
    """The parts of DatasetReader that windows use, over frames the test makes."""

    def __init__(self, frames: dict[str, dict[str, Any]], splits: dict[str, str | None], fps=20.0):
        self._frames = frames
        self._splits = splits
        self.dataset = SimpleNamespace(root=Path("/fake"), info={"fps": fps})

    def recordings(self) -> list[str]:
        return sorted(self._frames)

    def split(self, rid: str) -> str | None:
        return self._splits.get(rid)

    def frames(self, rid: str) -> dict[str, Any]:
        return self._frames[rid]

    def has_panoramas(self, rid: str) -> bool:
        return False


def _walk(n: int, seed: int = 0, segments: list[int] | None = None, fps: float = 20.0) -> dict:
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(rng.normal(0, 0.05, n))
    pos = np.cumsum(np.stack([np.cos(yaw), np.sin(yaw), rng.normal(0, 0.01, n)], 1), 0) * 0.07
    rot = Rotation.from_euler(
        "zyx", np.stack([yaw, rng.normal(0, 0.05, n), rng.normal(0, 0.05, n)], 1)
    )
    seg = np.zeros(n, np.int32) if segments is None else np.asarray(segments, np.int32)
    return {
        "t_ns": (np.arange(n) * (1e9 / fps)).astype(np.int64),
        "frame_index": np.arange(n, dtype=np.int32),
        "segment_id": seg,
        "track_id": np.zeros(n, np.int32),
        "position_m": pos,
        "orientation_xyzw": rot.as_quat(),
    }


def test_states_are_those_of_the_ego_frame_at_t() -> None:
    f = _walk(260)
    w = Windows([FakeReader({"a": f}, {"a": "train"})], WindowSpec(100, 100, 20.0))
    assert len(w) == 260 - 199
    for i in (0, 17, len(w) - 1):
        item = w[i]
        t = int(item["frame_index"])
        t_we = ego_frame(f["position_m"][t], f["orientation_xyzw"][t])
        want = to_ego_states(
            f["position_m"][t - 99 : t + 101], f["orientation_xyzw"][t - 99 : t + 101], t_we
        )
        np.testing.assert_allclose(item["past"], want[:100], atol=1e-5)
        np.testing.assert_allclose(item["future"], want[100:], atol=1e-5)
        np.testing.assert_allclose(item["past"][-1, :3], 0, atol=1e-6)  # origin at t
    batch = w.batch([0, 17])
    np.testing.assert_allclose(batch["future"][1], w[17]["future"])


def test_windows_never_cross_a_segment_or_a_track() -> None:
    seg = [0] * 230 + [1] * 150 + [2] * 210
    f = _walk(len(seg), segments=seg)
    f["track_id"] = np.asarray([0] * 380 + [1] * 210, np.int32)
    w = Windows([FakeReader({"a": f}, {"a": "train"})], WindowSpec(100, 100, 20.0))
    t = w.index[:, 1]
    # segment 0: 230 frames -> 31 windows; segment 1 is too short; track 1: 210 -> 11
    assert len(w) == 31 + 11
    for ti in t:
        span = np.arange(ti - 99, ti + 101)
        assert len(set(np.asarray(seg)[span])) == 1 and len(set(f["track_id"][span])) == 1


def test_rate_horizons_and_stride_come_from_the_spec() -> None:
    f = _walk(400)
    w = Windows([FakeReader({"a": f}, {"a": "train"})], WindowSpec(8, 12, 2.5, stride=2))
    k = 8  # 20 Hz frames per 2.5 Hz step
    assert w.steps == [k]
    first = 7 * k
    np.testing.assert_array_equal(w.index[:3, 1], [first, first + 2 * k, first + 4 * k])
    item = w[1]
    assert item["past"].shape == (8, 9) and item["future"].shape == (12, 9)
    t = int(item["frame_index"])
    t_we = ego_frame(f["position_m"][t], f["orientation_xyzw"][t])
    frames = t + k * np.arange(1, 13)
    want = to_ego_states(f["position_m"][frames], f["orientation_xyzw"][frames], t_we)
    np.testing.assert_allclose(item["future"], want, atol=1e-5)
    with pytest.raises(Exception, match="does not divide"):
        Windows([FakeReader({"a": f}, {"a": "train"})], WindowSpec(8, 12, 3.0))


def test_splits_are_by_recording_seeded_and_stable() -> None:
    frames = {f"r{i:03d}": _walk(10) for i in range(200)}
    named = {"r000": "test", "r001": "val"}
    splits = assign_splits([FakeReader(frames, named)], seed=3)
    assert splits[RecordingKey("/fake", "r000")] == "test"
    assert splits[RecordingKey("/fake", "r001")] == "val"
    shares = {s: sum(v == s for v in splits.values()) / 200 for s in ("train", "val", "test")}
    assert 0.7 < shares["train"] < 0.9 and 0.03 < shares["val"] < 0.18
    fewer = assign_splits([FakeReader(dict(list(frames.items())[:50]), named)], seed=3)
    assert all(splits[k] == v for k, v in fewer.items())  # adding recordings moves none
    other = assign_splits([FakeReader(frames, named)], seed=4)
    assert other != splits


def test_too_short_recordings_say_how_many_seconds_are_needed() -> None:
    f = _walk(150)
    with pytest.raises(WindowError, match=r"needs 10 s .* longest segment is 7.45 s"):
        Windows([FakeReader({"a": f}, {"a": "train"})], WindowSpec(100, 100, 20.0))


def test_nan_in_the_data_names_the_recording_and_frame() -> None:
    f = _walk(300)
    f["position_m"][123, 1] = np.nan
    with pytest.raises(WindowError, match=r"recording a \(/fake\): frame 123 has a non-finite"):
        Windows([FakeReader({"a": f}, {"a": "train"})], WindowSpec(100, 100, 20.0))


def test_latents_are_cached_per_vae_and_never_stale(built_dataset: Path, tmp_path: Path) -> None:
    reader = DatasetReader(built_dataset)
    calls = []

    def encode(tag: float):
        def f(panos: np.ndarray) -> np.ndarray:
            calls.append(len(panos))
            return np.repeat(panos[:, 3, 90, 180:182].astype(np.float32) + tag, 2, axis=1)

        return f

    spec = WindowSpec(20, 20, 20.0)
    cache = LatentCache(tmp_path, "a" * 64, encode(0.0), 4)
    w = Windows([reader], spec, "train", latents=cache)
    n = len(reader.frames("walk")["t_ns"])
    assert sum(calls) == n
    item = w[5]
    t = int(item["frame_index"])
    np.testing.assert_array_equal(item["latent"][:2], reader.panorama("walk", t)[3, 90, 180:182])
    np.testing.assert_array_equal(
        item["future_latents"][0, :2], reader.panorama("walk", t + 1)[3, 90, 180:182]
    )
    Windows([reader], spec, "train", latents=LatentCache(tmp_path, "a" * 64, encode(0.0), 4))
    assert sum(calls) == n  # read from the cache
    w2 = Windows([reader], spec, "train", latents=LatentCache(tmp_path, "b" * 64, encode(1.0), 4))
    assert sum(calls) == 2 * n  # another VAE: encoded again
    np.testing.assert_array_equal(w2[5]["latent"], item["latent"] + 1.0)


def test_augmented_windows_are_the_windows_of_a_mirrored_and_scaled_world() -> None:
    """Mirroring and scaling a batch in its ego frames gives the ego states of the same walk
    mirrored (M p, M R M with M = diag(1, -1, 1)) and scaled in the world, window by window:
    a flip of the wrong 6-d entries, or a factor that differs between past and future, fails."""
    from egonav_model.windows import ego_states_batch

    rng = np.random.default_rng(5)
    n, p, f = 64, 4, 3
    pos = rng.normal(0, 3, (n, p + f, 3))
    rot = Rotation.random(n * (p + f), random_state=2).as_matrix().reshape(n, p + f, 3, 3)
    states = ego_states_batch(pos, rot, pos[:, p - 1], rot[:, p - 1]).astype(np.float32)
    batch = {"past": states[:, :p], "future": states[:, p:], "recording": np.zeros(n)}
    out = augment_states(batch, (0.5, 2.0), True, np.random.default_rng(9))
    draw = np.random.default_rng(9)
    factor = np.exp(draw.uniform(np.log(0.5), np.log(2.0), n))
    flip = draw.random(n) < 0.5
    assert 10 < flip.sum() < 54 and factor.min() < 0.7 and factor.max() > 1.4
    m = np.diag([1.0, -1.0, 1.0])
    for i in range(n):
        q, r = pos[i] * factor[i], rot[i]
        if flip[i]:
            q, r = q @ m, m @ r @ m
        want = ego_states_batch(q[None], r[None], q[None, p - 1], r[None, p - 1])[0]
        np.testing.assert_allclose(out["past"][i], want[:p], atol=1e-5)
        np.testing.assert_allclose(out["future"][i], want[p:], atol=1e-5)
    np.testing.assert_array_equal(batch["past"], states[:, :p])  # the input is left as it was
    assert out["recording"] is batch["recording"]
    same = augment_states(batch, (1.0, 1.0), False, np.random.default_rng(0))
    np.testing.assert_array_equal(same["future"], batch["future"])


def test_a_mirrored_panorama_is_the_render_of_the_mirrored_points() -> None:
    """The renderer's own panorama of points mirrored left to right (y -> -y) is
    mirror_panoramas of the panorama of the points: a column map off by one (360 - u), or a
    half-turn roll, puts thousands of pixels in the wrong column."""
    from egonav_data.stages.panorama import render_panorama

    rng = np.random.default_rng(3)
    n = 20_000
    pts = rng.normal(0, 1, (n, 3)) * [4.0, 4.0, 1.0]
    rgb = rng.integers(0, 255, (n, 3), dtype=np.uint8)
    cls = rng.integers(0, 8, n, dtype=np.uint8)
    pano = render_panorama(pts, rgb, cls)
    mirrored = render_panorama(pts * [1.0, -1.0, 1.0], rgb, cls)
    filled = pano[3] != 255
    assert filled.sum() > 5_000
    got = mirror_panoramas(pano)
    # a point on a column boundary may fall either side of it: allow a handful
    assert (got != mirrored).any(axis=0).sum() < 10
    np.testing.assert_array_equal(mirror_panoramas(got), pano)
    assert got.flags["C_CONTIGUOUS"]


def _latent_batch(n: int, flip_tag: float) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(1)
    batch = {
        "past": rng.normal(size=(n, 4, 9)).astype(np.float32),
        "future": rng.normal(size=(n, 3, 9)).astype(np.float32),
        "latent": np.arange(n, dtype=np.float32)[:, None].repeat(2, 1),
        "future_latents": np.arange(n, dtype=np.float32)[:, None, None].repeat(3, 1).repeat(2, 2),
        "panorama": rng.integers(0, 255, (n, 5, 180, 360), dtype=np.uint8),
    }
    batch["latent_mirror"] = batch["latent"] + flip_tag
    batch["future_latents_mirror"] = batch["future_latents"] + flip_tag
    return batch


def test_mirrored_windows_take_the_latents_and_panorama_of_the_mirrored_scene() -> None:
    """A window mirrored by augment_states gets its mirrored panorama's latents (at t and of
    its future) and its panorama mirrored; an unmirrored one keeps its own: a mirror that
    flips the path alone (the scene left as it was) or swaps the wrong rows fails."""
    batch = _latent_batch(32, 1000.0)
    out = augment_states(batch, (1.0, 1.0), True, np.random.default_rng(4))
    flip = np.random.default_rng(4).random(32) < 0.5
    assert 5 < flip.sum() < 27
    np.testing.assert_array_equal(out["past"][flip], batch["past"][flip] * MIRROR)
    np.testing.assert_array_equal(out["past"][~flip], batch["past"][~flip])
    np.testing.assert_array_equal(out["latent"][flip], batch["latent_mirror"][flip])
    np.testing.assert_array_equal(out["latent"][~flip], batch["latent"][~flip])
    np.testing.assert_array_equal(out["future_latents"][flip], batch["future_latents"][flip] + 1000)
    np.testing.assert_array_equal(out["future_latents"][~flip], batch["future_latents"][~flip])
    np.testing.assert_array_equal(out["panorama"][flip], batch["panorama"][flip][..., ::-1])
    np.testing.assert_array_equal(out["panorama"][~flip], batch["panorama"][~flip])
    assert "latent_mirror" not in out and "future_latents_mirror" not in out
    np.testing.assert_array_equal(batch["latent"][:, 0], np.arange(32))  # input untouched
    every = mirror_windows(batch)
    np.testing.assert_array_equal(every["latent"], batch["latent_mirror"])
    np.testing.assert_array_equal(every["future"], batch["future"] * MIRROR)


def test_latents_without_their_mirrored_twins_are_not_mirrored() -> None:
    batch = _latent_batch(4, 1.0)
    del batch["latent_mirror"], batch["future_latents_mirror"]
    with pytest.raises(ConfigError, match="mirrored_latents=True"):
        augment_states(batch, (1.0, 1.0), True, np.random.default_rng(0))
    # without mirroring the latents stay as they are
    same = augment_states(batch, (1.0, 1.0), False, np.random.default_rng(0))
    np.testing.assert_array_equal(same["latent"], batch["latent"])


def test_mirrored_latents_are_the_encoding_of_the_mirrored_panoramas(
    built_dataset: Path, tmp_path: Path
) -> None:
    """Windows(mirrored_latents=True) hold, beside each latent, the encoding of the same
    frame's panorama mirrored, cached in files of their own: a cache that handed back the
    unmirrored latents, or mixed the two files, fails."""
    reader = DatasetReader(built_dataset)
    calls = []

    def encode(panos: np.ndarray) -> np.ndarray:
        calls.append(len(panos))  # the mean depth code of each quarter of the columns
        return panos[:, 3].reshape(len(panos), 180, 4, 90).mean(axis=(1, 3)).astype(np.float32)

    spec = WindowSpec(20, 20, 20.0)
    w = Windows(
        [reader], spec, "train", latents=LatentCache(tmp_path, "c" * 64, encode, 4),
        mirrored_latents=True,
    )  # fmt: skip
    n = len(reader.frames("walk")["t_ns"])
    assert sum(calls) == 2 * n
    calls.clear()
    item = w[7]
    t = int(item["frame_index"])
    row = encode(reader.panorama("walk", t)[None])[0]
    assert row[0] != row[-1] or row[1] != row[2]  # the test would not see a missed flip
    np.testing.assert_array_equal(item["latent"], row)
    np.testing.assert_allclose(item["latent_mirror"], row[::-1], rtol=1e-6)
    ahead = encode(reader.panorama("walk", t + 3)[None])[0]
    np.testing.assert_allclose(item["future_latents_mirror"][2], ahead[::-1], rtol=1e-6)
    files = sorted(x.name for x in (tmp_path / ("c" * 16)).iterdir())
    assert sum("-mirror." in f for f in files) == 2 and len(files) == 4
    calls.clear()
    again = Windows(
        [reader], spec, "train", latents=LatentCache(tmp_path, "c" * 64, encode, 4),
        mirrored_latents=True,
    )  # fmt: skip
    assert not calls  # both read back
    np.testing.assert_allclose(again[7]["latent_mirror"], row[::-1], rtol=1e-6)
    plain = Windows([reader], spec, "train", latents=LatentCache(tmp_path, "c" * 64, encode, 4))
    assert "latent_mirror" not in plain[7]
