"""One synthetic walk in every container: the same dataset, the right values, SPEC's layout."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.parquet as pq

from egonav_data import Dataset, ingest, load_frames, load_keyframes
from egonav_data.geometry import matrix
from egonav_data.stages.depth import decode_depth_png
from egonav_data.store.layout import decode_color_jpeg
from egonav_data.synth import Camera, Renderer, SynthConfig, make_world, write_synthetic_recording

from .conftest import assert_keyframe_rule


def test_same_walk_same_dataset_from_mcap_ros1_and_ros2(
    tiny_recordings: dict[str, Path], tmp_path: Path
) -> None:
    report = ingest(list(tiny_recordings.values()), tmp_path / "ds")
    assert report.ok, report.summary()
    ids = Dataset.open(tmp_path / "ds").recording_ids()
    frames = [load_frames(tmp_path / "ds", [i]) for i in ids]
    kfs = [load_keyframes(tmp_path / "ds", [i], images=True) for i in ids]
    for f, k in zip(frames[1:], kfs[1:], strict=True):
        np.testing.assert_array_equal(f["t_ns"], frames[0]["t_ns"])
        np.testing.assert_allclose(f["position_m"], frames[0]["position_m"], atol=1e-12)
        np.testing.assert_array_equal(k["frame_index"], kfs[0]["frame_index"])
        assert list(k["depth_png_mm"]) == list(kfs[0]["depth_png_mm"])
        assert list(k["color_jpeg"]) == list(kfs[0]["color_jpeg"])


def test_ingest_recovers_the_route_and_the_rendered_images(tmp_path: Path) -> None:
    cfg = SynthConfig(
        duration_s=6.0, width=128, height=80, rgbd_hz=15.0, pose_hz=200.0, seed=4, depth_noise=False
    )
    rec_path = tmp_path / "walk.mcap"
    truth = write_synthetic_recording(rec_path, cfg)
    rec = ingest([rec_path], tmp_path / "ds").recordings[0]
    assert rec.status == "done", rec.reason
    f = load_frames(tmp_path / "ds")
    t_s = (f["t_ns"] - truth["start_ns"]) / 1e9
    rt, rp = np.array(truth["route"]["t_s"]), np.array(truth["route"]["position_m"])
    want = np.stack([np.interp(t_s, rt, rp[:, k]) for k in range(3)], axis=1)
    assert np.abs(f["position_m"] - want).max() < 0.01
    assert_keyframe_rule(f, load_keyframes(tmp_path / "ds"))
    # the keyframe holds the scene as the camera saw it: depth equals a fresh render where valid
    k = load_keyframes(tmp_path / "ds", images=True)
    assert rec.keyframes == len(k["t_ns"]) >= 3
    world, _walk = make_world(cfg)
    intr = truth["intrinsics"]
    cam = Camera(intr["width"], intr["height"], intr["fx"], intr["fy"], intr["cx"], intr["cy"])
    renderer = Renderer(world, cam)
    for i in (1, len(k["t_ns"]) - 1):
        view = renderer.render(k["T_world_camera"][i])
        got = decode_depth_png(k["depth_png_mm"][i])
        valid = (got > 0) & (view.depth_m > 0)
        assert valid.mean() > 0.25  # the 10 px cleanup band is wide at 128x80
        np.testing.assert_allclose(got[valid], view.depth_m[valid], atol=0.0011)
        rgb = decode_color_jpeg(k["color_jpeg"][i])
        assert rgb.shape == (cam.height, cam.width, 3)
    # T_world_camera is the body pose at the image time times the /tf_static extrinsic
    t_bc = np.array(truth["T_body_camera"])
    fi = int(k["frame_index"][0])
    t_wb = matrix(f["position_m"][fi], f["orientation_xyzw"][fi])
    np.testing.assert_allclose(k["T_world_camera"][0], t_wb @ t_bc, atol=1e-6)


def _fixed_list_of_double(t: pa.DataType, size: int) -> None:
    assert pa.types.is_fixed_size_list(t) and t.list_size == size
    assert pa.types.is_float64(t.value_type)


def test_layout_and_columns_follow_the_spec(tiny_mcap: Path, tmp_path: Path) -> None:
    root = tmp_path / "ds"
    ingest([tiny_mcap], root)
    info = json.loads((root / "meta/info.json").read_text())
    assert info["format_version"] == 1 and info["fps"] == 20.0
    assert info["class_names"] == [
        "floor",
        "stair",
        "door",
        "wall",
        "obstacle",
        "human",
        "terrain",
        "other",
    ]
    marker = json.loads((root / "meta/recordings/walk.json").read_text())
    for key in ("recording_id", "source", "source_sha256", "config_hash", "status", "counts"):
        assert key in marker
    assert marker["status"] == "done" and len(marker["source_sha256"]) == 64
    # the partition folder carries recording_id, the files do not (one source of it)
    frames = pq.read_table(root / "frames/recording_id=walk/part-0.parquet")
    types = {f.name: str(f.type) for f in frames.schema}
    assert "recording_id" not in types and types["frame_index"] == "int32"
    folder = pq.read_table(root / "frames")
    assert folder.column("recording_id").to_pylist() == ["walk"] * frames.num_rows
    assert types["t_ns"] == "int64" and types["segment_id"] == "int32"
    for name, size in (
        ("position_m", 3),
        ("orientation_xyzw", 4),
        ("velocity_mps", 3),
        ("angular_velocity_radps", 3),
    ):
        _fixed_list_of_double(frames.schema.field(name).type, size)
    assert types["is_keyframe"] == "bool" and types["keyframe_index"] == "int32"
    kf = pq.read_table(root / "keyframes/recording_id=walk/part-0.parquet")
    ktypes = {f.name: str(f.type) for f in kf.schema}
    _fixed_list_of_double(kf.schema.field("T_world_camera").type, 16)
    for name in ("color_jpeg", "depth_png_mm", "semantic_png"):
        assert ktypes[name] == "binary"
    assert ktypes["segmenter"] == "string" and ktypes["width"] == "int32"
    assert (
        pq.ParquetFile(root / "frames/recording_id=walk/part-0.parquet")
        .metadata.row_group(0)
        .column(0)
        .compression
        == "ZSTD"
    )
    # hive partitioning: other tools read the folder as it is
    ds = pads.dataset(root / "frames", format="parquet", partitioning="hive")
    assert ds.count_rows() == frames.num_rows
    # frame_index is 0.. within the recording, 20 Hz
    fi = frames.column("frame_index").to_numpy()
    assert fi.tolist() == list(range(len(fi)))
    assert np.all(np.diff(frames.column("t_ns").to_numpy()) == 50_000_000)


def _recompress(src: Path, dst: Path, compression: str) -> None:
    from mcap.reader import make_reader
    from mcap.writer import CompressionType
    from mcap.writer import Writer as McapWriter

    kinds = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}
    with src.open("rb") as fi, dst.open("wb") as fo:
        w = McapWriter(fo, compression=kinds[compression], chunk_size=50_000)
        w.start(profile="ros2", library="test")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in make_reader(fi).iter_messages():
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding, schemas[channel.schema_id]
                )
            w.add_message(
                channels[channel.id], message.log_time, message.data, message.publish_time
            )
        w.finish()


def test_chunk_compressions_give_the_same_dataset(tiny_mcap: Path, tmp_path: Path) -> None:
    """Chunks in zstd or lz4 (the reader streams them) or uncompressed (it slices them), of
    50 kB as the mcap library writes them: the same dataset, byte for byte."""
    paths = []
    for kind in ("none", "lz4", "zstd"):
        p = tmp_path / f"walk_{kind}.mcap"
        _recompress(tiny_mcap, p, kind)
        paths.append(p)
    report = ingest(paths, tmp_path / "ds")
    assert report.ok, report.summary()
    tables = [
        pq.read_table(tmp_path / f"ds/{t}/recording_id={p.stem}/part-0.parquet")
        for p in paths
        for t in ("frames", "keyframes")
    ]
    for i in range(2, len(tables)):
        assert tables[i].equals(tables[i % 2]), i


def test_peeked_messages_carry_their_headers(tiny_mcap: Path) -> None:
    from egonav_data import open_recording
    from egonav_data.recording.decode import image_header
    from egonav_data.recording.mcap import PEEK_BYTES

    topic = "/camera/camera/color/image_raw"
    with open_recording(tiny_mcap) as r:
        full = [m for m in r.messages([topic])]
        peek = [m for m in r.messages([topic], peek=[topic])]
        again = list(r.fetch([m.locator for m in peek[:3]]))
    assert len(full) == len(peek) > 10
    assert all(len(p.data) <= PEEK_BYTES < len(f.data) for p, f in zip(peek, full, strict=True))
    assert [image_header(p) for p in peek] == [image_header(f) for f in full]
    assert [bytes(m.data) for m in again] == [bytes(m.data) for m in full[:3]]
