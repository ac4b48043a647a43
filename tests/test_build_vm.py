"""egonav-build-vm: panoramas for every frame, segmenters, resuming, bad input, real data."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from egonav_cli.build_vm import main as build_main

from egonav_data import (
    DatasetError,
    IngestConfig,
    ingest,
    load_frames,
    load_keyframes,
    load_panoramas,
)
from egonav_data.pipeline.build_vm import VmConfig, _keyframe_at, build_vm
from egonav_data.stages.semantics import GeometricSegmenter
from egonav_data.synth import SynthConfig, write_synthetic_recording

from .conftest import real, snapshot
from .rigs import ingested_walk


@pytest.fixture(scope="module")
def walk_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return ingested_walk(
        tmp_path_factory.mktemp("vm"), duration_s=12.0, width=160, height=96, seed=2
    )


def test_a_panorama_for_every_frame_and_labelled_keyframes(walk_dataset: Path) -> None:
    report = build_vm(walk_dataset, VmConfig(segmenter="groundtruth"), force=True)
    assert report.ok, report.summary()
    frames = load_frames(walk_dataset)
    table = pq.read_table(walk_dataset / "vm/recording_id=walk/part-0.parquet")
    assert table.num_rows == len(frames["t_ns"])
    assert table.column("frame_index").to_pylist() == list(range(len(frames["t_ns"])))
    assert table.column("t_ns").to_pylist() == frames["t_ns"].tolist()
    assert {len(b) for b in table.column("panorama").to_pylist()} == {324_000}
    pano = load_panoramas(walk_dataset, "walk")
    assert pano.shape == (len(frames["t_ns"]), 5, 180, 360)
    # at the start only the first keyframe is remembered: what lies ahead, nothing behind
    first = pano[0]
    assert (first[3, 90:150, 160:200] != 255).mean() > 0.1
    assert (first[3, :, :40] != 255).mean() == 0.0
    # later the memory holds the corridor walked through too; the floor is below the horizon
    later = pano[len(pano) // 2]
    assert (later[3, 90:150, :20] != 255).mean() > 0.1
    floor_rows = np.nonzero(later[4] == 0)[0]
    assert floor_rows.size and floor_rows.min() >= 90
    # keyframes carry their labels: for groundtruth, the recording's own
    kf = pq.read_table(walk_dataset / "keyframes/recording_id=walk/part-0.parquet")
    assert set(kf.column("segmenter").to_pylist()) == {"groundtruth"}
    for i in range(kf.num_rows):
        labels = cv2.imdecode(np.frombuffer(kf.column("semantic_png")[i].as_py(), np.uint8), -1)
        np.testing.assert_array_equal(labels, _keyframe_at(kf, i).groundtruth)


def test_resumes_and_redoes_on_request(walk_dataset: Path) -> None:
    build_vm(walk_dataset, VmConfig(segmenter="groundtruth"), force=True)
    before = snapshot(walk_dataset / "vm")
    again = build_vm(walk_dataset, VmConfig(segmenter="groundtruth"))
    assert [r.status for r in again.recordings] == ["skipped"]
    assert snapshot(walk_dataset / "vm") == before
    other = build_vm(walk_dataset, VmConfig(segmenter="geometric"))
    assert [r.status for r in other.recordings] == ["done"]
    assert not list(walk_dataset.rglob(".tmp-*"))


def test_geometric_segmenter_against_the_ground_truth(walk_dataset: Path) -> None:
    kf = pq.read_table(walk_dataset / "keyframes/recording_id=walk/part-0.parquet")
    seg = GeometricSegmenter()
    inter, union = np.zeros(8), np.zeros(8)
    for i in range(kf.num_rows):
        k = _keyframe_at(kf, i)
        lab, gt, valid = seg(k), k.groundtruth, k.depth_m > 0
        for c in range(8):
            inter[c] += ((lab == c) & (gt == c) & valid).sum()
            union[c] += (((lab == c) | (gt == c)) & valid).sum()
    iou = inter / np.maximum(union, 1)
    assert iou[0] > 0.6, iou  # floor
    assert iou[3] > 0.6, iou  # wall


def test_bad_input_is_refused_and_the_dataset_untouched(tmp_path: Path) -> None:
    src = real("evo_pose_bags", "freiburg1_xyz-groundtruth.txt")
    ingest([src], tmp_path / "poses")
    before = snapshot(tmp_path / "poses")
    with pytest.raises(DatasetError, match="no keyframes"):
        build_vm(tmp_path / "poses")
    assert snapshot(tmp_path / "poses") == before
    # groundtruth classes asked of a recording that has none
    kitchen = real("sevenscenes_redkitchen")
    ingest([kitchen], tmp_path / "kitchen", IngestConfig(world_up="-y"))
    before = snapshot(tmp_path / "kitchen")
    r = build_vm(tmp_path / "kitchen", VmConfig(segmenter="groundtruth"))
    assert not r.ok and "no ground-truth classes" in r.recordings[0].reason
    assert snapshot(tmp_path / "kitchen") == before
    with pytest.raises(Exception, match="unknown segmenter"):
        VmConfig(segmenter="dinov2")
    out = CliRunner().invoke(build_main, [str(tmp_path / "nothing")])
    assert out.exit_code == 2 and "not an EgoNav dataset" in out.output


def test_sevenscenes_panoramas_filled_where_the_camera_looked(tmp_path: Path) -> None:
    ingest([real("sevenscenes_redkitchen")], tmp_path / "ds", IngestConfig(world_up="-y"))
    r = CliRunner().invoke(build_main, [str(tmp_path / "ds"), "-q"])
    assert r.exit_code == 0, r.output
    pano = load_panoramas(tmp_path / "ds", "sevenscenes_redkitchen")
    first = pano[0]
    filled = first[3] != 255
    # one keyframe, the camera looking ahead: filled around column 180, empty behind
    ahead = filled[70:110, 165:195].mean()
    behind = np.concatenate([filled[:, :40], filled[:, -40:]], axis=1).mean()
    assert ahead > 0.4 and behind == 0.0
    rows, cols = np.nonzero(filled)  # within the camera's 57 x 45 degree view, about
    assert cols.min() >= 140 and cols.max() <= 220 and rows.min() >= 55 and rows.max() <= 125
    k = load_keyframes(tmp_path / "ds")
    assert len(k["t_ns"]) > 5


def test_workers_give_the_same_panoramas_and_previews_are_written(tmp_path: Path) -> None:
    for seed in (1, 3):
        rec = tmp_path / f"w{seed}.mcap"
        write_synthetic_recording(rec, SynthConfig(duration_s=4.0, width=96, height=64, seed=seed))
    assert ingest([tmp_path / "w1.mcap", tmp_path / "w3.mcap"], tmp_path / "a").ok
    assert ingest([tmp_path / "w1.mcap", tmp_path / "w3.mcap"], tmp_path / "b").ok
    assert build_vm(tmp_path / "a", VmConfig(segmenter="groundtruth")).ok
    r = CliRunner().invoke(
        build_main,
        [
            str(tmp_path / "b"),
            "--segmenter",
            "groundtruth",
            "--workers",
            "2",
            "--preview",
            "2",
            "-q",
        ],
    )
    assert r.exit_code == 0, r.output
    for rid in ("w1", "w3"):
        np.testing.assert_array_equal(
            load_panoramas(tmp_path / "a", rid), load_panoramas(tmp_path / "b", rid)
        )
        for suffix in ("_panoramas.png", "_top.png"):
            assert (tmp_path / "b" / "previews" / f"{rid}{suffix}").stat().st_size > 10_000


def test_damaged_keyframes_fail_alone_and_unknown_columns_are_kept(tmp_path: Path) -> None:
    for seed in (7, 8):
        write_synthetic_recording(
            tmp_path / f"k{seed}.mcap", SynthConfig(duration_s=3.0, width=64, height=48, seed=seed)
        )
    ds = tmp_path / "ds"
    assert ingest([tmp_path / "k7.mcap", tmp_path / "k8.mcap"], ds).ok
    # k7: a NaN principal point; k8: a column this toolkit does not know
    p7 = ds / "keyframes/recording_id=k7/part-0.parquet"
    t7 = pq.read_table(p7)
    cx = t7.schema.names.index("cx")
    pq.write_table(t7.set_column(cx, "cx", pa.array([float("nan")] * t7.num_rows)), p7)
    p8 = ds / "keyframes/recording_id=k8/part-0.parquet"
    t8 = pq.read_table(p8)
    pq.write_table(t8.append_column("lab_note", pa.array(["x"] * t8.num_rows)), p8)
    before = snapshot(ds / "keyframes/recording_id=k7")
    r = build_vm(ds, VmConfig(segmenter="groundtruth"))
    status = {x.recording_id: x for x in r.recordings}
    assert status["k7"].status == "failed" and "cx = nan" in status["k7"].reason
    assert status["k8"].status == "done"
    assert not (ds / "vm/recording_id=k7").exists()
    assert snapshot(ds / "keyframes/recording_id=k7") == before
    kept = pq.read_table(p8)
    assert kept.column("lab_note").to_pylist() == ["x"] * t8.num_rows
    assert set(kept.column("segmenter").to_pylist()) == {"groundtruth"}
    # panoramas deleted by hand: the next run notices and builds them again
    shutil.rmtree(ds / "vm/recording_id=k8")
    again = build_vm(ds, VmConfig(segmenter="groundtruth"), recording_ids=["k8"])
    assert [x.status for x in again.recordings] == ["done"]
    assert len(load_panoramas(ds, "k8")) == again.recordings[0].panoramas
    for bad in (float("nan"), float("inf"), 1e-7, -1.0):
        with pytest.raises(Exception, match="voxel_m must be"):
            VmConfig(voxel_m=bad)
