"""The keyframe window behind the visual memory: which keyframes, spans, and shared cells."""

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
from egonav_data.stages.panorama import RenderCloud, Renderer
from egonav_data.stages.pointcloud import PointCloud, Thinning, backproject
from egonav_data.synth import SynthConfig, write_synthetic_recording

S = 1_000_000_000


def _cloud(points: list[list[float]], cls: int) -> PointCloud:
    p = np.array(points, float)
    return PointCloud(p, np.full((len(p), 3), cls, np.uint8), np.full(len(p), cls, np.uint8))


FAR = np.full(2, 100.0)  # seen from 100 m at least: the last band, 0.5 m cells


def test_window_keeps_the_last_seconds_and_the_newest_keyframe_wins_a_cell() -> None:
    w = KeyframeWindow(window_s=5.0, max_keyframes=32, thinning=Thinning(2.0, 0.5))
    # (a point's least distance to the frames decides its band; at 100 m the cap decides)
    w.add(0, 0, _cloud([[1.1, 0.1, 0.1], [3.1, 0.1, 0.1]], 1), FAR)
    w.add(1, 2 * S, _cloud([[1.2, 0.2, 0.2], [5.1, 0.1, 0.1]], 2), FAR)
    cloud, changed = w.at(1 * S)
    assert changed and len(cloud) == 2 and set(cloud.channels[3, :2]) == {1}
    assert w.at(1 * S + 50_000_000)[1] is False  # nothing came or went
    cloud, changed = w.at(3 * S)
    # the voxel at x 1..1.5 is seen by both: keyframe 1's point wins it
    pts = {tuple(np.round(p, 1)) for p in cloud.points_m}
    assert changed and pts == {(1.2, 0.2, 0.2), (3.1, 0.1, 0.1), (5.1, 0.1, 0.1)}
    assert cloud.channels[3, -1] == 7 and cloud.channels[:3, -1].tolist() == [0, 0, 0]
    # keyframe 0 leaves 5 s after it came; its other voxel goes with it
    cloud, _ = w.at(5 * S)
    assert w.keyframe_indices == [1] and len(cloud) == 2


def test_window_holds_at_most_max_keyframes() -> None:
    w = KeyframeWindow(window_s=5.0, max_keyframes=3)
    for i in range(6):
        w.add(i, i * 100_000_000, _cloud([[float(i), 0.0, 0.0]], i))
    cloud, _ = w.at(S)
    assert w.keyframe_indices == [3, 4, 5] and sorted(cloud.xyz[0]) == [3.0, 4.0, 5.0]


def test_a_new_span_starts_the_window_afresh() -> None:
    """A keyframe of an earlier (track, segment) never enters a later one's panoramas, even
    within 5 s; nor do keyframes added but not yet in the window when the span ends."""
    w = KeyframeWindow(window_s=5.0, max_keyframes=32)
    w.add(0, 0, _cloud([[1.0, 0.0, 0.0]], 1), span=0)
    w.add(1, 1 * S, _cloud([[2.0, 0.0, 0.0]], 2), span=0)
    assert len(w.at(0, span=0)[0]) == 1  # keyframe 1 pending: it comes at 1 s
    w.add(2, 2 * S, _cloud([[3.0, 0.0, 0.0]], 3), span=1)
    cloud, changed = w.at(2 * S, span=1)
    assert changed and w.keyframe_indices == [2] and cloud.xyz[0].tolist() == [3.0]
    assert w.at(3 * S, span=1)[1] is False


def test_cells_follow_the_distance_band() -> None:
    """Up close the cells are a fraction of a degree, far away they reach the cap: two
    points 3 mm apart are both kept 0.5 m from the nearest frame, one of them at 8 m."""
    th = Thinning(cell_deg=0.5, max_cell_m=0.05)
    pts = np.array([[0.0101, 0.0101, 0.0101], [0.0131, 0.0101, 0.0101]])
    assert len(th.select(pts, np.full(2, 0.5))[0]) == 2
    assert len(th.select(pts, np.full(2, 8.0))[0]) == 1
    np.testing.assert_allclose(
        th.cell_m(th.bands(np.array([0.1, 1.01, 50.0]))),
        [np.radians(0.5) * 0.25, np.radians(0.5) * 1.0, 0.05],
    )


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
    """Every few frames: the keyframes of the last 5 s, each lifted whole and thinned on its
    own (a point's band from its distance to the box of the bodies of the frames that
    remember the keyframe; cells of 0.7 degrees at the band's lower distance, at most 5 cm;
    the point nearest a cell's centre), cells shared with a newer keyframe dropped (sets of
    cells, one at a time), points over 10 m away dropped, rendered by render_panorama: the
    same panorama, pixel for pixel."""
    frames = load_frames(built)
    kf = pq.read_table(built / "keyframes/recording_id=w/part-0.parquet")
    keyframes = [_keyframe_at(kf, i) for i in range(kf.num_rows)]
    origin = keyframes[0].t_world_camera[:3, 3]
    f_t, f_pos = frames["t_ns"], frames["position_m"]
    clouds = []
    for i, k in enumerate(keyframes):
        labels = cv2.imdecode(np.frombuffer(kf.column("semantic_png")[i].as_py(), np.uint8), -1)
        c = backproject(k.depth_m, k.camera, k.t_world_camera, k.rgb, labels, np.inf)
        body = f_pos[(f_t >= k.t_ns) & (f_t < k.t_ns + 5 * S)]
        gap = np.maximum(np.maximum(body.min(0) - c.points_m, c.points_m - body.max(0)), 0)
        near = np.linalg.norm(gap, axis=1)
        c = c.take(near <= 10.0)
        near = near[near <= 10.0]
        band = np.floor(np.log(np.maximum(near, 0.25) / 0.25) / np.log(2**0.5))
        band = np.minimum(band, 9)  # the first band of 5 cm cells
        size = np.minimum(np.radians(0.7) * 0.25 * (2**0.5) ** band, 0.05)
        off = (c.points_m - origin) / size[:, None]
        cells = np.floor(off).astype(int)
        dist = ((off - cells - 0.5) ** 2).sum(1)
        best: dict[tuple[int, ...], int] = {}
        for j, cell in enumerate(zip(band.astype(int), *cells.T, strict=True)):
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
        cloud = RenderCloud.from_arrays(pts[near], union.rgb[near], union.classes[near])
        want = Renderer().render(cloud, fill=True)
        # the same points; float32 rounding at pixel edges (the build's offsets are from
        # the window's origin) and the order among equidistant points aside, equal
        assert (want != panos[i]).any(axis=0).mean() < 1e-3, i
        checked += 1
    assert checked >= 10
