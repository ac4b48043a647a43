"""The keyframe window behind the visual memory: which keyframes, and newest-wins voxels."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from egonav_data import ingest, load_frames, load_panoramas
from egonav_data.geometry import ego_frame, invert
from egonav_data.pipeline.build_vm import VmConfig, _keyframe_at, build_vm
from egonav_data.stages.memory import KeyframeWindow
from egonav_data.stages.panorama import render_panorama
from egonav_data.stages.pointcloud import PointCloud, backproject
from egonav_data.synth import SynthConfig, write_synthetic_recording

S = 1_000_000_000


def _cloud(points: list[list[float]], cls: int) -> PointCloud:
    p = np.array(points, float)
    return PointCloud(p, np.full((len(p), 3), cls, np.uint8), np.full(len(p), cls, np.uint8))


def test_window_keeps_the_last_seconds_and_the_newest_keyframe_wins_a_voxel() -> None:
    w = KeyframeWindow(window_s=5.0, max_keyframes=32, voxel_m=0.5)
    w.add(0, 0, _cloud([[1.1, 0.1, 0.1], [3.1, 0.1, 0.1]], 1))
    w.add(1, 2 * S, _cloud([[1.2, 0.2, 0.2], [5.1, 0.1, 0.1]], 2))
    cloud, changed = w.at(1 * S)
    assert changed and len(cloud) == 2 and set(cloud.channels[3, :2]) == {1}
    assert w.at(1 * S + 50_000_000)[1] is False  # nothing came or went
    cloud, changed = w.at(3 * S)
    # the voxel at x 1..1.5 is seen by both: keyframe 1's point wins it
    pts = {tuple(np.round(p, 1)) for p in cloud.xyz.T}
    assert changed and pts == {(1.2, 0.2, 0.2), (3.1, 0.1, 0.1), (5.1, 0.1, 0.1)}
    assert cloud.channels[3, -1] == 7 and cloud.channels[:3, -1].tolist() == [0, 0, 0]
    # keyframe 0 leaves 5 s after it came; its other voxel goes with it
    cloud, _ = w.at(5 * S)
    assert w.keyframe_indices == [1] and len(cloud) == 2


def test_window_holds_at_most_max_keyframes() -> None:
    w = KeyframeWindow(window_s=5.0, max_keyframes=3, voxel_m=0.0)
    for i in range(6):
        w.add(i, i * 100_000_000, _cloud([[float(i), 0.0, 0.0]], i))
    cloud, _ = w.at(S)
    assert w.keyframe_indices == [3, 4, 5] and sorted(cloud.xyz[0]) == [3.0, 4.0, 5.0]


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("mem")
    write_synthetic_recording(
        folder / "w.mcap", SynthConfig(duration_s=10.0, width=128, height=80, seed=4)
    )
    assert ingest([folder / "w.mcap"], folder / "ds").ok
    assert build_vm(folder / "ds", VmConfig(segmenter="groundtruth")).ok
    return folder / "ds"


def test_panoramas_equal_a_plain_recomputation(built: Path) -> None:
    """Every few frames: the keyframes of the last 5 s, each lifted and voxelled on its own,
    voxels shared with a newer keyframe dropped (sets of cells, one at a time), points over
    10 m away dropped, rendered by render_panorama: the same panorama, pixel for pixel."""
    frames = load_frames(built)
    kf = pq.read_table(built / "keyframes/recording_id=w/part-0.parquet")
    keyframes = [_keyframe_at(kf, i) for i in range(kf.num_rows)]
    origin = keyframes[0].t_world_camera[:3, 3]
    clouds = []
    for i, k in enumerate(keyframes):
        labels = cv2.imdecode(np.frombuffer(kf.column("semantic_png")[i].as_py(), np.uint8), -1)
        c = backproject(k.depth_m, k.camera, k.t_world_camera, k.rgb, labels, np.inf)
        off = (c.points_m - origin) / 0.05
        cells = np.floor(off).astype(int)
        dist = ((off - cells - 0.5) ** 2).sum(1)
        best: dict[tuple[int, ...], int] = {}
        for j, cell in enumerate(map(tuple, cells)):
            if cell not in best or dist[j] < dist[best[cell]]:
                best[cell] = j
        clouds.append((k.t_ns, best, c))
    panos = load_panoramas(built, "w")
    checked = 0
    for i in range(0, len(frames["t_ns"]), 17):
        t = int(frames["t_ns"][i])
        window = [c for c in clouds if t - 5 * S < c[0] <= t][-32:]
        parts, newer = [], set()
        for _t, best, c in reversed(window):
            keep = sorted(j for cell, j in best.items() if cell not in newer)
            newer |= set(best)
            parts.append(c.take(np.array(keep, int)))
        union = PointCloud.concat(parts)
        t_ew = invert(ego_frame(frames["position_m"][i], frames["orientation_xyzw"][i]))
        pts = union.points_m @ t_ew[:3, :3].T + t_ew[:3, 3]
        near = np.linalg.norm(pts, axis=1) <= 10.0
        want = render_panorama(pts[near], union.rgb[near], union.classes[near])
        # the same points; the z-buffer's order among equidistant points aside, equal
        assert (want != panos[i]).any(axis=0).mean() < 1e-4, i
        checked += 1
    assert checked >= 10
