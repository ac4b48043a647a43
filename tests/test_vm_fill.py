"""The visual memory against a render of every valid depth pixel (SPEC §3.4): the thinned
panoramas fill at least 97% of the pixels a full render fills, with the same depth code
within the quantisation (|ΔD| <= 1), on real and synthetic keyframes; and the full render
here is a reference written from the definition (no code of the renderer's)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from egonav_data import Dataset, IngestConfig, ingest, load_frames, load_panoramas
from egonav_data.geometry import ego_frame, invert
from egonav_data.pipeline.build_vm import VmConfig, _keyframe_at, build_vm
from egonav_data.stages.pointcloud import Thinning
from egonav_data.synth import SynthConfig, write_synthetic_recording

from .conftest import real

WINDOW_NS = 5_000_000_000


def reference_depth_codes(points_e: np.ndarray, max_range_m: float = 10.0) -> np.ndarray:
    """(180, 360) D of points (N, 3) in the ego frame, straight from SPEC §3.4: column
    floor((atan2(x, y) deg + 90 + 360) mod 360), row floor(90 - elevation) clipped, the
    nearest point of a pixel, D = floor(min(d, 10) / 10 * 255) but never the empty 255."""
    x, y, z = points_e.T
    d = np.sqrt(x * x + y * y + z * z)
    near = d <= max_range_m
    x, y, z, d = x[near], y[near], z[near], d[near]
    u = np.floor((np.degrees(np.arctan2(x, y)) + 90 + 360) % 360).astype(np.int64)
    v = np.clip(np.floor(90 - np.degrees(np.arctan2(z, np.hypot(x, y)))), 0, 179).astype(int)
    lin = v * 360 + u
    order = np.lexsort((d, lin))  # by pixel, then nearest first
    first = order[np.r_[True, lin[order][1:] != lin[order][:-1]]]
    out = np.full(180 * 360, 255, np.uint8)
    out[lin[first]] = np.minimum(np.floor(np.minimum(d[first], 10) / 10 * 255), 254)
    return out.reshape(180, 360)


def _all_points(kf_table: pa.Table, i: int) -> tuple[int, np.ndarray]:
    """A keyframe's t_ns and every valid depth pixel as a world point (N, 3)."""
    k = _keyframe_at(kf_table, i)
    v, u = np.nonzero(k.depth_m > 0)
    z = k.depth_m[v, u].astype(np.float64)
    cam = np.stack([(u - k.camera.cx) / k.camera.fx * z, (v - k.camera.cy) / k.camera.fy * z, z], 1)
    t = k.t_world_camera
    return k.t_ns, cam @ t[:3, :3].T + t[:3, 3]


def fill_shares(ds: Path, rid: str, every: int) -> list[float]:
    """Per checked frame: the share of the pixels the full render fills that the built
    panorama fills with |ΔD| <= 1."""
    kf = pq.read_table(Dataset.open(ds).table_path("keyframes", rid))
    clouds = [_all_points(kf, i) for i in range(kf.num_rows)]
    frames = load_frames(ds, [rid])
    panos = load_panoramas(ds, rid)
    shares = []
    for i in range(0, len(frames["t_ns"]), every):
        t = int(frames["t_ns"][i])
        window = [p for tk, p in clouds if t - WINDOW_NS < tk <= t][-32:]
        if not window:
            continue
        t_ew = invert(ego_frame(frames["position_m"][i], frames["orientation_xyzw"][i]))
        pts = np.concatenate(window) @ t_ew[:3, :3].T + t_ew[:3, 3]
        want = reference_depth_codes(pts)
        got = panos[i][3]
        full = want != 255
        same = full & (got != 255) & (np.abs(got.astype(int) - want.astype(int)) <= 1)
        shares.append(same.sum() / max(full.sum(), 1))
    return shares


def _check(shares: list[float]) -> None:
    assert len(shares) >= 5
    assert np.mean(shares) >= 0.97, (np.mean(shares), min(shares))
    assert min(shares) >= 0.95, (np.mean(shares), min(shares))


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("fill")
    write_synthetic_recording(
        folder / "s.mcap", SynthConfig(duration_s=4.0, width=424, height=240, seed=3)
    )
    assert ingest([folder / "s.mcap"], folder / "ds").ok
    return folder / "ds"


def test_synthetic_424x240_fills_what_every_point_fills(synthetic: Path) -> None:
    assert build_vm(synthetic, VmConfig(segmenter="groundtruth"), force=True).ok
    _check(fill_shares(synthetic, "s", every=7))


def test_a_metric_grid_fails_the_same_check(
    synthetic: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """What the check catches: every point in the last band, a 5 cm grid coarse up close
    (the thinning before this one)."""
    monkeypatch.setattr(Thinning, "bands", lambda self, near: np.full(len(near), 31))
    assert build_vm(synthetic, VmConfig(segmenter="groundtruth"), force=True).ok
    assert np.mean(fill_shares(synthetic, "s", every=7)) < 0.9


@pytest.mark.slow
def test_synthetic_848x480_fills_what_every_point_fills(tmp_path: Path) -> None:
    write_synthetic_recording(
        tmp_path / "w.mcap",
        SynthConfig(duration_s=5.0, width=848, height=480, seed=5, render_downscale=2),
    )
    assert ingest([tmp_path / "w.mcap"], tmp_path / "ds").ok
    assert build_vm(tmp_path / "ds", VmConfig(segmenter="groundtruth")).ok
    _check(fill_shares(tmp_path / "ds", "w", every=11))


@pytest.mark.slow
def test_sevenscenes_640x480_fills_what_every_point_fills(tmp_path: Path) -> None:
    ingest([real("sevenscenes_redkitchen")], tmp_path / "ds", IngestConfig(world_up="-y"))
    assert build_vm(tmp_path / "ds", VmConfig(segmenter="geometric")).ok
    _check(fill_shares(tmp_path / "ds", "sevenscenes_redkitchen", every=23))
