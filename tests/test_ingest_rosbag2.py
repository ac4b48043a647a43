"""ROS 2 bags read through rosbags' reader: bags that rosbags' own writer made with settings
unlike ours (format version 9, zstd compression per message or per file, MCAP storage with
compression, no timestamp index) give the same dataset as the MCAP of the same walk."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from egonav_data import Dataset, ingest, load_frames, open_recording
from egonav_data.recording.rosbag2 import Ros2BagRecording

VARIANTS = {
    "v9_message_zstd": (9, StoragePlugin.SQLITE3, CompressionMode.MESSAGE),
    "v9_file_zstd": (9, StoragePlugin.SQLITE3, CompressionMode.FILE),
    "v8_mcap_message_zstd": (8, StoragePlugin.MCAP, CompressionMode.MESSAGE),
    "v9_no_index": (9, StoragePlugin.SQLITE3, CompressionMode.NONE),
}


def _copy_as_bag2(src: Path, dst: Path, version: int, storage, mode) -> Path:
    """Every message of `src` (our MCAP), bytes unchanged, into a bag rosbags writes."""
    store = get_typestore(Stores.LATEST)
    w = Writer(dst, version=version, storage_plugin=storage)
    if mode != CompressionMode.NONE:
        w.set_compression(mode, CompressionFormat.ZSTD)
    conns: dict[str, object] = {}
    with open_recording(src) as rec, w:
        for msg in rec.messages():
            if msg.topic not in conns:
                conns[msg.topic] = w.add_connection(msg.topic, msg.msgtype, typestore=store)
            w.write(conns[msg.topic], msg.log_time_ns, bytes(msg.data))
    return dst


@pytest.fixture(scope="module")
def reference(tiny_mcap: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ref") / "ds"
    assert ingest([tiny_mcap], out).ok
    return out


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_bags_rosbags_wrote_give_the_mcaps_dataset(
    variant: str, tiny_mcap: Path, reference: Path, tmp_path: Path
) -> None:
    version, storage, mode = VARIANTS[variant]
    bag = _copy_as_bag2(tiny_mcap, tmp_path / "walk", version, storage, mode)
    if variant == "v9_no_index":  # rosbag2 before Humble wrote no index on the timestamps
        (db,) = bag.glob("*.db3")
        with sqlite3.connect(db) as con:
            con.execute("DROP INDEX timestamp_idx")
    with open_recording(bag) as rec:
        assert isinstance(rec, Ros2BagRecording)
        names = {t.name: t for t in rec.topics()}
        assert names["/camera/camera/color/image_raw"].count == 41  # 4 s at 10 Hz
        assert names["/camera/camera/color/image_raw"].msgtype == "sensor_msgs/msg/Image"
    r = ingest([bag], tmp_path / "ds")
    assert r.ok, r.summary()
    assert not r.recordings[0].warnings
    ref = load_frames(reference)
    got = load_frames(tmp_path / "ds")
    for col in ("t_ns", "segment_id", "is_keyframe", "keyframe_index"):
        assert np.array_equal(ref[col], got[col]), col
    np.testing.assert_allclose(got["position_m"], ref["position_m"], atol=1e-12)
    a = Dataset.open(reference)
    b = Dataset.open(tmp_path / "ds")
    cols = ["t_ns", "image_t_ns", "T_world_camera", "color_jpeg", "depth_png_mm"]
    ka = pq.read_table(a.table_path("keyframes", "walk"), columns=cols)
    kb = pq.read_table(b.table_path("keyframes", "walk"), columns=cols)
    assert ka.num_rows > 0 and ka.equals(kb)  # the same images, byte for byte


def test_a_damaged_bag_fails_with_the_reason(tmp_path: Path) -> None:
    bag = tmp_path / "bad"
    bag.mkdir()
    (bag / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: sqlite3\n"
        "  relative_file_paths: [bad.db3]\n  topics_with_message_count: []\n"
        "  duration: {nanoseconds: 0}\n  starting_time: {nanoseconds_since_epoch: 0}\n"
        "  message_count: 0\n"
    )
    (bag / "bad.db3").write_bytes(b"not a database at all" * 100)
    r = ingest([bag], tmp_path / "ds")
    rec = r.recordings[0]
    assert rec.status == "failed"
    assert "not a readable ROS 2 bag" in rec.reason and "bad" in rec.reason
