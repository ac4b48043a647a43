"""Recordings whose messages are stored out of time order give the dataset of the sorted file.

MCAP does not require messages in time order, and a ROS 1 bag writer writes them as they come.
The reordered files are written here by the `mcap` library's writer and by rosbags' bag writer
(small chunks, lz4, bz2 or none: unlike our writer's 1 MiB zstd chunks) from a small synthetic
walk: message blocks swapped pairwise, and every message reversed. Each is ingested beside the
sorted original; the frames tables must be equal and nothing counted out of order.
"""

from __future__ import annotations

import hashlib
import itertools
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer
from rosbags.rosbag1 import Reader as Bag1Reader
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Rosbag2Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_typestore
from ruamel.yaml import YAML

from egonav_data import ingest
from egonav_data.config import IngestConfig
from egonav_data.recording import open_recording
from egonav_data.recording.base import ChunkSpan, ReorderWindow, merge_chunks
from egonav_data.store.layout import Dataset, load_frames, load_keyframes
from egonav_data.synth import SynthConfig, write_synthetic_recording
from egonav_data.types import RawMessage

WALK = SynthConfig(duration_s=4.0, width=64, height=48, rgbd_hz=10.0, pose_hz=100.0)
BLOCK = 90
"""Messages in a swapped block: about 0.6 s of the walk, more than the 0.5 s reorder window."""

Order = Callable[[list[Any]], list[Any]]


def swapped(items: list[Any]) -> list[Any]:
    """Blocks of BLOCK items, each pair of blocks swapped."""
    blocks = [items[i : i + BLOCK] for i in range(0, len(items), BLOCK)]
    for i in range(0, len(blocks) - 1, 2):
        blocks[i], blocks[i + 1] = blocks[i + 1], blocks[i]
    return list(itertools.chain.from_iterable(blocks))


def reversed_(items: list[Any]) -> list[Any]:
    return items[::-1]


def lag_s(log_times: list[int]) -> float:
    """How far (s) the file's order runs behind its newest message at worst."""
    newest = np.maximum.accumulate(np.array(log_times))
    return float((newest - np.array(log_times)).max()) / 1e9


def ingest_one(src: Path, out: Path) -> tuple[dict[str, np.ndarray], Any]:
    report = ingest([src], out, IngestConfig())
    (r,) = report.recordings
    assert r.status == "done", r.reason
    return load_frames(out), r


def assert_same_dataset(got: Path, want: Path) -> None:
    a, b = load_frames(got), load_frames(want)
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    ka, kb = load_keyframes(got, images=True), load_keyframes(want, images=True)
    for name in ("frame_index", "image_t_ns", "T_world_camera", "depth_png_mm", "color_jpeg"):
        np.testing.assert_array_equal(ka[name], kb[name], err_msg=name)


# ------------------------------------------------------------------ MCAP
@pytest.fixture(scope="module")
def sorted_mcap(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Our writer's walk, and its dataset."""
    folder = tmp_path_factory.mktemp("sorted")
    src = folder / "walk.mcap"
    write_synthetic_recording(src, WALK)
    _frames, r = ingest_one(src, folder / "ds")
    assert r.frames > 60 and r.keyframes > 1 and r.dropped.total() == 0
    return src, folder / "ds"


def rewrite_mcap(src: Path, dst: Path, order: Order, **writer: Any) -> list[int]:
    """`src`'s messages in `order`, by the mcap library's writer; their log times as written."""
    with src.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        items = [(c, m) for _s, c, m in reader.iter_messages(log_time_order=False)]
    items = order(items)
    dst.parent.mkdir(parents=True, exist_ok=True)
    with dst.open("wb") as f:
        w = Writer(f, **writer)
        w.start(profile="ros2", library="reorder-test")
        sids = {
            k: w.register_schema(s.name, s.encoding, s.data) for k, s in summary.schemas.items()
        }
        cids: dict[int, int] = {}
        for c, m in items:
            if c.id not in cids:
                cids[c.id] = w.register_channel(c.topic, c.message_encoding, sids[c.schema_id])
            w.add_message(cids[c.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    return [m.log_time for _c, m in items]


CHUNKED = {"chunk_size": 32 * 1024, "compression": CompressionType.LZ4}
NO_SUMMARY = {
    "chunk_size": 20 * 1024,
    "compression": CompressionType.NONE,
    "index_types": IndexType.NONE,
    "repeat_channels": False,
    "repeat_schemas": False,
    "use_statistics": False,
    "use_summary_offsets": False,
}
UNCHUNKED = {"use_chunking": False, "compression": CompressionType.NONE}


@pytest.mark.parametrize(
    ("order", "writer"),
    [
        pytest.param(swapped, CHUNKED, id="swapped"),
        pytest.param(reversed_, CHUNKED, id="reversed"),
        pytest.param(reversed_, NO_SUMMARY, id="reversed-no-index"),
    ],
)
def test_mcap_out_of_order_gives_the_sorted_dataset(
    sorted_mcap: tuple[Path, Path], tmp_path: Path, order: Order, writer: dict[str, Any]
) -> None:
    src, want = sorted_mcap
    dst = tmp_path / "src" / "walk.mcap"
    log_times = rewrite_mcap(src, dst, order, **writer)
    assert lag_s(log_times) > IngestConfig().reorder_window_s  # beyond what sync could mend
    _frames, r = ingest_one(dst, tmp_path / "ds")
    assert r.dropped.out_of_order == 0 and r.dropped.total() == 0
    assert not [w for w in r.warnings if "order" in w]
    assert_same_dataset(tmp_path / "ds", want)
    # the digest is the file's, though the reader jumped around in it
    marker = Dataset.open(tmp_path / "ds").markers()["walk"]
    assert marker["source_sha256"] == hashlib.sha256(dst.read_bytes()).hexdigest()


def test_mcap_messages_come_in_log_time_order(sorted_mcap: tuple[Path, Path], tmp_path: Path):
    """Every message, once, in time order: the reader's own output, all topics."""
    src, _ = sorted_mcap
    dst = tmp_path / "walk.mcap"
    written = rewrite_mcap(src, dst, reversed_, **CHUNKED)
    with open_recording(dst) as rec:
        got = [m.log_time_ns for m in rec.messages()]
    assert got == sorted(written)


def test_mcap_without_chunks_is_mended_within_the_window(
    sorted_mcap: tuple[Path, Path], tmp_path: Path
) -> None:
    """A file written without chunks indexes no times: blocks swapped within the reorder
    window are put back; a reversed one cannot be, and says so."""
    src, want = sorted_mcap
    near = tmp_path / "near" / "walk.mcap"
    assert lag_s(rewrite_mcap(src, near, swapped, **UNCHUNKED)) < 2.0
    _frames, r = ingest_one(near, tmp_path / "ds_near")
    assert r.dropped.total() == 0
    assert_same_dataset(tmp_path / "ds_near", want)

    far = tmp_path / "far" / "walk.mcap"
    rewrite_mcap(src, far, reversed_, **UNCHUNKED)
    report = ingest([far], tmp_path / "ds_far")
    (late,) = [w for r in report.recordings for w in r.warnings if "out of time order" in w]
    assert "read late" in late


# ------------------------------------------------------------------ ROS 1 bags
@pytest.fixture(scope="module")
def sorted_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("sorted_bag")
    src = folder / "walk.bag"
    write_synthetic_recording(src, WALK, "ros1-bag")
    _frames, r = ingest_one(src, folder / "ds")
    assert r.frames > 60 and r.keyframes > 1 and r.dropped.total() == 0
    return src, folder / "ds"


def rewrite_bag(src: Path, dst: Path, order: Order, compression: str) -> list[int]:
    """`src`'s messages in `order`, by rosbags' writer (24 KiB chunks)."""
    with Bag1Reader(src) as reader:
        conns = list(reader.connections)
        items = [(c.id, t, bytes(d)) for c, t, d in reader.messages()]
    items = order(items)
    dst.parent.mkdir(parents=True, exist_ok=True)
    writer = Bag1Writer(dst)
    writer.chunk_threshold = 24 * 1024
    if compression == "bz2":
        writer.set_compression(Bag1Writer.CompressionFormat.BZ2)
    with writer:
        out = {
            c.id: writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest)
            for c in conns
        }
        for cid, t, data in items:
            writer.write(out[cid], t, data)
    return [t for _c, t, _d in items]


def cut_index(bag: Path) -> None:
    """Drop the bag's index, as a recorder killed before closing the bag leaves it."""
    data = bag.read_bytes()
    at = data.index(b"index_pos=") + len(b"index_pos=")
    (index_pos,) = struct.unpack_from("<Q", data, at)
    bag.write_bytes(data[:index_pos])


@pytest.mark.parametrize(
    ("order", "compression", "indexed"),
    [
        pytest.param(swapped, "none", True, id="swapped"),
        pytest.param(reversed_, "bz2", True, id="reversed"),
        pytest.param(reversed_, "none", False, id="reversed-no-index"),
    ],
)
def test_bag_out_of_order_gives_the_sorted_dataset(
    sorted_bag: tuple[Path, Path], tmp_path: Path, order: Order, compression: str, indexed: bool
) -> None:
    src, want = sorted_bag
    dst = tmp_path / "src" / "walk.bag"
    log_times = rewrite_bag(src, dst, order, compression)
    assert lag_s(log_times) > IngestConfig().reorder_window_s
    if not indexed:
        cut_index(dst)
    _frames, r = ingest_one(dst, tmp_path / "ds")
    assert r.dropped.out_of_order == 0 and r.dropped.total() == 0
    assert_same_dataset(tmp_path / "ds", want)
    marker = Dataset.open(tmp_path / "ds").markers()["walk"]
    assert marker["source_sha256"] == hashlib.sha256(dst.read_bytes()).hexdigest()


# ------------------------------------------------------------------ the helpers
def _msg(t_s: float, locator: Any = None) -> RawMessage:
    return RawMessage("/x", "t", round(t_s * 1e9), b"", "cdr", t_s if locator is None else locator)


def test_merge_chunks_holds_only_what_overlaps_the_present() -> None:
    """A chunk spanning the whole recording (a late static transform, say) must not make the
    merge hold every chunk: messages go on as soon as no chunk to come can precede them."""
    wide = ChunkSpan(900, 0, 10_000_000_000)
    narrow = [
        ChunkSpan(100 * k, k * 1_000_000_000, k * 1_000_000_000 + 900_000_000) for k in range(9)
    ]
    contents = {s.offset: [_msg(s.start_ns / 1e9), _msg(s.end_ns / 1e9)] for s in narrow}
    contents[900] = [_msg(10.0), _msg(0.5)]
    loaded: list[int] = []

    def load(span: ChunkSpan) -> list[RawMessage]:
        loaded.append(span.offset)
        return contents[span.offset]

    out = []
    for m in merge_chunks([*narrow[::-1], wide], load):
        out.append((m.log_time_ns, len(loaded)))
    assert [t for t, _ in out] == sorted(
        t for msgs in contents.values() for t in (m.log_time_ns for m in msgs)
    )
    # the message at 2.0 s went on before the chunk at 4 s was read
    assert dict(out)[2_000_000_000] <= 4


def test_reorder_window_holds_within_and_counts_what_comes_late() -> None:
    msg = _msg
    window = ReorderWindow(window_ns=1_000_000_000)
    out: list[RawMessage] = []
    for t in (0.0, 0.5, 0.2, 1.4, 3.0, 0.1, 3.2):
        out.extend(window.push(msg(t)))
    out.extend(window.drain())
    assert [m.locator for m in out] == [0.0, 0.2, 0.5, 1.4, 0.1, 3.0, 3.2]
    assert window.late == 1  # 0.1 s came 2.9 s after 3.0 s: beyond the window


# ------------------------------------------------------------------ ROS 2 bags split in files
def write_split_bag(src: Path, dst: Path, storage: str, compression: str = "") -> None:
    """`src`'s messages in a ROS 2 bag of two files written by rosbags' writer, their times
    interleaved (blocks of 40 messages, about 0.3 s, alternate between the files) and
    metadata.yaml listing the later-starting file first."""
    with src.open("rb") as f:
        reader = make_reader(f)
        items = [(s.name, c, m) for s, c, m in reader.iter_messages(log_time_order=True)]
    store = get_typestore(Stores.LATEST)
    parts = []
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    for part in (0, 1):
        path = dst.parent / f"part{part}"
        writer = Rosbag2Writer(path, version=8, storage_plugin=plugin)
        if compression:
            writer.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
        with writer:
            conns: dict[str, Any] = {}
            for k, (msgtype, c, m) in enumerate(items):
                if (k // 40) % 2 != part:
                    continue
                if c.topic not in conns:
                    conns[c.topic] = writer.add_connection(c.topic, msgtype, typestore=store)
                writer.write(conns[c.topic], m.log_time, m.data)
        parts.append(path)
    dst.mkdir(parents=True)
    yaml = YAML()
    metas = [
        yaml.load((p / "metadata.yaml").read_text())["rosbag2_bagfile_information"] for p in parts
    ]
    merged = metas[0]
    files, rel = [], []
    for i, (p, meta) in enumerate(zip(parts[::-1], metas[::-1], strict=True)):  # part 1 first
        (f,) = meta["files"]
        name = f"walk_{i}{Path(f['path']).suffix}"
        (p / f["path"]).rename(dst / name)
        files.append({**f, "path": name})
        rel.append(name)
    merged["files"], merged["relative_file_paths"] = files, rel
    merged["message_count"] = sum(m["message_count"] for m in metas)
    counts: dict[str, int] = {}
    for meta in metas:
        for t in meta["topics_with_message_count"]:
            counts[t["topic_metadata"]["name"]] = (
                counts.get(t["topic_metadata"]["name"], 0) + t["message_count"]
            )
    for t in merged["topics_with_message_count"]:
        t["message_count"] = counts[t["topic_metadata"]["name"]]
    start = min(m["starting_time"]["nanoseconds_since_epoch"] for m in metas)
    end = max(
        m["starting_time"]["nanoseconds_since_epoch"] + m["duration"]["nanoseconds"] for m in metas
    )
    merged["starting_time"]["nanoseconds_since_epoch"] = start
    merged["duration"]["nanoseconds"] = end - start
    with (dst / "metadata.yaml").open("w") as out:
        yaml.dump({"rosbag2_bagfile_information": merged}, out)


@pytest.mark.parametrize(
    ("storage", "compression"),
    [
        pytest.param("mcap", "", id="mcap"),  # our MCAP reader, file by file, merged
        pytest.param("sqlite3", "", id="sqlite3"),  # rosbags, in sorted windows
        pytest.param("mcap", "zstd", id="mcap-zstd"),  # rosbags (compressed), in windows
    ],
)
def test_a_bag_split_in_overlapping_files_gives_the_sorted_dataset(
    sorted_mcap: tuple[Path, Path], tmp_path: Path, storage: str, compression: str
) -> None:
    src, want = sorted_mcap
    dst = tmp_path / "src" / "walk"
    write_split_bag(src, dst, storage, compression)
    rec = open_recording(dst)
    try:
        times = [m.log_time_ns for m in rec.messages()]
    finally:
        rec.close()
    assert len(times) == sum(1 for _ in make_reader(src.open("rb")).iter_messages())
    assert times == sorted(times)
    _frames, r = ingest_one(dst, tmp_path / "ds")
    assert r.dropped.out_of_order == 0 and r.dropped.total() == 0
    assert_same_dataset(tmp_path / "ds", want)
