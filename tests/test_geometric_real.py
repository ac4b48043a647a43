"""The geometric segmenter on real depth: 7-Scenes keyframes (a Kinect v1, quantised depth, a
world 26 degrees off level) against hand labels (tests/data/labels/), a ray-cast scene with
Kinect-like depth steps in a tilted world, and the hand-label files themselves."""

from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from scipy.spatial.transform import Rotation

from egonav_data import ingest
from egonav_data.config import IngestConfig
from egonav_data.errors import ConfigError
from egonav_data.geometry import world_up_rotation
from egonav_data.pipeline.build_vm import _keyframe_at
from egonav_data.stages.semantics import GeometricSegmenter, Keyframe
from egonav_data.stages.semantics.hand_labels import (
    IGNORE,
    LabelScore,
    load_polygon_labels,
    rasterise,
    score_labels,
)
from egonav_data.types import CameraIntrinsics

from .conftest import real

LABELS = Path(__file__).parent / "data" / "labels" / "sevenscenes_redkitchen.json"
FLOOR, STAIR, WALL, OBSTACLE, OTHER = 0, 1, 3, 4, 7


@pytest.fixture(scope="module")
def kitchen(tmp_path_factory: pytest.TempPathFactory) -> pa.Table:
    """The 7-Scenes sample's keyframes as ingest makes them: Y-down source, `world_up -y`."""
    ds = tmp_path_factory.mktemp("kitchen") / "ds"
    report = ingest([real("sevenscenes_redkitchen")], ds, IngestConfig(world_up="-y"))
    assert report.ok, report.summary()
    return pq.read_table(next((ds / "keyframes").glob("recording_id=*/part-0.parquet")))


def _labelled(table: pa.Table) -> list[tuple[Keyframe, np.ndarray]]:
    """The hand-labelled keyframes with their labels (7-Scenes frame N lies at N / 30 s)."""
    labels = load_polygon_labels(LABELS)
    names = [f"frame-{round(t * 30 / 1e9):06d}" for t in table.column("image_t_ns").to_pylist()]
    out = [(_keyframe_at(table, i), labels[n]) for i, n in enumerate(names) if n in labels]
    assert len(out) == len(labels) == 3
    return out


def _score(seg: GeometricSegmenter, pairs: list[tuple[Keyframe, np.ndarray]]) -> LabelScore:
    return score_labels(
        [seg(k) for k, _ in pairs], [t for _, t in pairs], [k.depth_m > 0 for k, _ in pairs]
    )


def test_kitchen_keyframes_against_the_hand_labels(kitchen: pa.Table) -> None:
    """Floors measured: the segmenter reaches floor 0.89, wall 0.71, obstacle 0.95 IoU and
    0.95 accuracy; the one before (normals from 2-pixel differences, +Z trusted as up, walls
    above 1.6 m) reached 0.18, 0.03, 0.67 and 0.65."""
    score = _score(GeometricSegmenter(), _labelled(kitchen))
    assert score.pixels > 500_000, score.summary()
    assert score.iou[FLOOR] > 0.80, score.summary()
    assert score.iou[WALL] > 0.60, score.summary()
    assert score.iou[OBSTACLE] > 0.88, score.summary()
    assert score.accuracy > 0.90, score.summary()


def test_every_kitchen_keyframe_is_labelled_and_none_has_stairs(kitchen: pa.Table) -> None:
    """Valid depth gets a class (not `other`, which the one before gave 13% of it), and the
    chair seats and table tops at a step's height are not a flight of stairs (3.4% before)."""
    seg = GeometricSegmenter()
    counts = np.zeros(8)
    for i in range(kitchen.num_rows):
        k = _keyframe_at(kitchen, i)
        labels = seg(k)
        assert labels.shape == k.depth_m.shape and labels.dtype == np.uint8
        assert np.all(labels[k.depth_m <= 0] == OTHER)
        counts += np.bincount(labels[k.depth_m > 0], minlength=8)
    share = counts / counts.sum()
    assert share[OTHER] < 0.03 and share[STAIR] < 0.01, share.round(3)
    assert share[FLOOR] > 0.04 and share[WALL] > 0.06, share.round(3)


def test_up_comes_from_the_surfaces_not_only_the_world_z(kitchen: pa.Table) -> None:
    """The kitchen's world, as ingest leaves it, is 26 degrees off level; levelled by hand,
    the labels hardly change (the up is found from the keyframes' own surfaces). Given in
    the source's own Y-down frame (ingest without `world_up -y`) they fall apart: the up
    reaches the segmenter through ingest's `world_up`."""
    pairs = _labelled(kitchen)
    seg = GeometricSegmenter()
    level = np.eye(4)
    level[:3, :3] = Rotation.align_vectors([[0, 0, 1]], [[0.018, -0.445, 0.895]])[0].as_matrix()
    source = np.eye(4)
    source[:3, :3] = world_up_rotation("-y").T
    agree = []
    for k, _ in pairs:
        levelled = Keyframe(k.index, k.t_ns, k.rgb, k.depth_m, k.camera, level @ k.t_world_camera)
        valid = k.depth_m > 0
        agree.append((seg(k) == seg(levelled))[valid].mean())
    assert min(agree) > 0.97, agree
    y_down = [
        (Keyframe(k.index, k.t_ns, k.rgb, k.depth_m, k.camera, source @ k.t_world_camera), t)
        for k, t in pairs
    ]
    assert _score(seg, y_down).accuracy < 0.7


def test_the_segmenter_stays_fast_on_real_keyframes(kitchen: pa.Table) -> None:
    """CPU time a 640x480 keyframe: about 12-20 ms on the 2-core build machine under load
    (docs/vm.md); four times that fails (e.g. a KD-tree normal search per keyframe)."""
    seg = GeometricSegmenter()
    frames = [_keyframe_at(kitchen, i) for i in range(kitchen.num_rows)]
    seg(frames[0])
    times = []
    for k in frames:
        t = time.process_time()
        seg(k)
        times.append(time.process_time() - t)
    assert float(np.median(times)) < 0.08, times


# --------------------------------------------------------------------- a ray-cast scene
def _box(lo: tuple[float, ...], hi: tuple[float, ...]) -> o3d.t.geometry.TriangleMesh:
    m = o3d.geometry.TriangleMesh.create_box(*np.subtract(hi, lo))
    m.translate(lo)
    return o3d.t.geometry.TriangleMesh.from_legacy(m)


def _scene(tilt_deg: float) -> tuple[Keyframe, np.ndarray, np.ndarray]:
    """A floor, a flight of four 16 cm steps, a table whose top is at three steps' height
    (48 cm) and a wall 2.6 m high 5 m ahead, seen by a 320x240 camera 1.4 m up, pitched
    down 15 degrees, with a Kinect's depth steps (1/8 px disparity at 585 px and 7.5 cm),
    in a world whose +Z lies `tilt_deg` off the true up. Returns the keyframe, what each
    pixel hit, and where it hit a surface facing up."""
    parts = {
        "floor": [_box((-1, -4, -0.1), (7, 4, 0))],
        "step": [_box((2.0 + 0.3 * i, 0.4, 0), (4.0, 1.6, 0.16 * (i + 1))) for i in range(4)],
        "table": [_box((2.0, -1.7, 0.0), (3.0, -0.7, 0.48))],
        "wall": [_box((5.0, -4, 0), (5.2, 4, 2.6))],
    }
    scene = o3d.t.geometry.RaycastingScene()
    names = {}
    for name, meshes in parts.items():
        for m in meshes:
            names[scene.add_triangles(m)] = name
    w, h, f = 320, 240, 292.5
    optical = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])
    r_wc = Rotation.from_euler("y", 15, degrees=True).as_matrix() @ optical
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays_c = np.stack([(u - w / 2) / f, (v - h / 2) / f, np.ones((h, w))], axis=-1)
    origin = np.broadcast_to([0.0, 0.0, 1.4], rays_c.shape)
    hit = scene.cast_rays(
        o3d.core.Tensor.from_numpy(
            np.ascontiguousarray(np.concatenate([origin, rays_c @ r_wc.T], -1), np.float32)
        )
    )
    z = hit["t_hit"].numpy()  # along rays of unit z: the depth
    z = np.where(np.isfinite(z) & (z < 8.0), z, 0.0)
    step = 0.125 / (585.0 * 0.075)
    depth = np.where(z > 0, 1.0 / (np.round(1.0 / np.maximum(z, 1e-3) / step) * step), 0.0)
    what = np.full(z.shape, "", object)
    for g, name in names.items():
        what[hit["geometry_ids"].numpy() == g] = name
    facing_up = hit["primitive_normals"].numpy()[..., 2] > 0.9
    t_wc = np.eye(4)
    t_wc[:3, :3], t_wc[:3, 3] = r_wc, (0.0, 0.0, 1.4)
    tilt = np.eye(4)
    tilt[:3, :3] = Rotation.from_euler("x", tilt_deg, degrees=True).as_matrix()
    cam = CameraIntrinsics(f, f, w / 2, h / 2, w, h)
    k = Keyframe(0, 0, np.zeros((h, w, 3), np.uint8), depth.astype(np.float32), cam, tilt @ t_wc)
    return k, what, facing_up


@pytest.mark.parametrize("tilt_deg", [0.0, 25.0])
def test_floor_stairs_table_and_wall_of_a_kinect_scene(tilt_deg: float) -> None:
    """Measured 0.96 floor, 0.90 of the treads stair, no table top stair, 0.86 wall at both
    tilts. The one before made the table top a stair (0.96) and, tilted, lost the floor
    (0.23 floor)."""
    k, what, up = _scene(tilt_deg)
    labels = GeometricSegmenter()(k)

    def share(mask: np.ndarray, cls: int) -> float:
        assert mask.sum() > 1000
        return float((labels[mask] == cls).mean())

    assert share(what == "floor", FLOOR) > 0.9
    assert share((what == "step") & up, STAIR) > 0.8
    assert share((what == "table") & up, STAIR) < 0.05
    assert share((what == "table") & up, OBSTACLE) > 0.9
    assert share(what == "wall", WALL) > 0.75


# --------------------------------------------------------------------- hand-label files
def test_label_pngs_are_the_polygons_rasterised() -> None:
    """The PNGs beside the JSON are what its polygons give (regenerate them with
    `python -m egonav_data.stages.semantics.hand_labels FILE.json` after an edit)."""
    labels = load_polygon_labels(LABELS)
    folder = LABELS.with_suffix("")
    assert sorted(p.name for p in folder.glob("*.png")) == sorted(f"{n}.labels.png" for n in labels)
    for name, want in labels.items():
        got = cv2.imread(str(folder / f"{name}.labels.png"), cv2.IMREAD_UNCHANGED)
        assert got is not None and got.shape == (480, 640) and np.array_equal(got, want), name
        assert set(np.unique(want)) <= {FLOOR, WALL, OBSTACLE, IGNORE}


def test_rasterise_paints_in_order_and_scores_skip_ignored_and_edges() -> None:
    shapes: list[dict[str, object]] = [
        {"class": "wall", "rect": [0, 0, 39, 29]},
        {"class": "floor", "polygon": [[0, 20], [39, 20], [39, 29], [0, 29]]},
        {"class": "ignore", "rect": [30, 0, 39, 29]},
    ]
    t = rasterise(shapes, (30, 40))
    assert t[5, 5] == WALL and t[25, 5] == FLOOR and t[5, 35] == IGNORE
    valid = np.ones(t.shape, bool)
    perfect = score_labels([t.copy()], [t], [valid])
    assert perfect.accuracy == 1.0 and perfect.iou[WALL] == 1.0 and perfect.iou[FLOOR] == 1.0
    swapped = np.where(t == WALL, FLOOR, WALL).astype(np.uint8)
    wrong = score_labels([swapped], [t], [valid])
    assert wrong.accuracy == 0.0 and wrong.iou[WALL] == 0.0
    # not scored: ignored pixels (columns 30-39), those within 2 px of a class edge (rows
    # 18-21, columns 28-29), those without depth
    assert score_labels([t], [t], [valid], border_px=2).pixels == (30 - 4) * (30 - 2)
    assert score_labels([t], [t], [np.zeros(t.shape, bool)]).pixels == 0


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ({"format": "geojson", "images": []}, 'no "format"'),
        ({"format": "egonav-polygon-labels", "version": 3, "images": []}, "version 3"),
        ({"images": [{"size": [4, 4], "shapes": []}]}, 'no "frame"'),
        ({"images": [{"frame": "f", "size": [4], "shapes": []}]}, "size"),
        (
            {"images": [{"frame": "f", "size": [4, 4], "shapes": [{"class": "sofa"}]}]},
            "class 'sofa' is not one of",
        ),
        (
            {
                "images": [
                    {"frame": "f", "size": [4, 4], "shapes": [{"class": "wall", "polygon": [[0]]}]}
                ]
            },
            r"shapes\[0\]: \"polygon\"",
        ),
    ],
)
def test_bad_label_files_are_refused(doc: dict, message: str, tmp_path: Path) -> None:
    doc = {"format": "egonav-polygon-labels", "version": 1} | doc
    p = tmp_path / "labels.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match=message):
        load_polygon_labels(p)
