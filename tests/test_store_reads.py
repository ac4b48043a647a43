"""The read API: exact reads by (recording, frame), only the row groups needed, no copies,
consistency with the frames, splits; and other tools reading the tables as they are."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from egonav_data import DatasetError, DatasetReader, ingest, load_panoramas
from egonav_data.store import typed_safe_id

from .conftest import copy_dataset


def _vm_rows(root: Path, rid: str) -> tuple[np.ndarray, list[bytes]]:
    t = pq.read_table(root / f"vm/recording_id={rid}/part-0.parquet")
    return t.column("frame_index").to_numpy(), t.column("panorama").to_pylist()


def test_a_panorama_by_frame_is_that_frames_row(built_dataset: Path) -> None:
    r = DatasetReader(built_dataset)
    fi, raw = _vm_rows(built_dataset, "walk")
    for f in (0, 1, 63, 64, 100, len(fi) - 1):
        want = np.frombuffer(raw[int(np.flatnonzero(fi == f)[0])], np.uint8).reshape(5, 180, 360)
        np.testing.assert_array_equal(r.panorama("walk", f), want)
    # any order, repeats allowed, order kept
    asked = [100, 3, 100, 64]
    got = r.panoramas("walk", asked)
    for g, f in zip(got, asked, strict=True):
        np.testing.assert_array_equal(g, r.panorama("walk", f))
    assert not np.array_equal(got[0], got[1])  # the walk moves: frames differ


def test_a_frame_without_a_panorama_is_a_key_error_never_a_neighbour(built_dataset: Path) -> None:
    r = DatasetReader(built_dataset)
    n = len(r.frames("walk")["t_ns"])
    for bad in (n, n + 5, -1):
        with pytest.raises(KeyError, match=f"frame {bad} has no panorama"):
            r.panorama("walk", bad)
    with pytest.raises(KeyError, match="frame"):
        load_panoramas(built_dataset, "walk", [0, n + 1])
    with pytest.raises(KeyError, match="'nope' is not in dataset"):
        r.panorama("nope", 0)
    # no whole number is no frame: truncating 3.7 would give frame 3's panorama
    for bad in (3.7, "5", [2, 3.5], True):
        with pytest.raises(TypeError, match="frame ind"):
            r.panoramas("walk", bad if isinstance(bad, list) else [bad])
    with pytest.raises(TypeError, match="frame index 3.7 is not a whole number"):
        r.panorama("walk", 3.7)
    for huge in (1e20, np.uint64(2**63 + 5)):  # cast to int64 they would name another frame
        with pytest.raises(KeyError, match="has no panorama"):
            r.panorama("walk", huge)
    np.testing.assert_array_equal(r.panorama("walk", 3.0), r.panorama("walk", 3))
    np.testing.assert_array_equal(r.panorama("walk", np.int16(3)), r.panorama("walk", 3))


def test_a_missing_keyframes_table_is_damage_not_pose_only(
    built_dataset: Path, tmp_path: Path
) -> None:
    root = copy_dataset(built_dataset, tmp_path / "ds")
    r = DatasetReader(root)
    assert not r.is_pose_only("walk")
    import shutil

    shutil.rmtree(root / "vm" / "recording_id=walk")
    assert not r.is_pose_only("walk")  # keyframes, no vm/ yet: build-vm has work to do
    (root / "keyframes" / "recording_id=walk" / "part-0.parquet").unlink()
    with pytest.raises(DatasetError, match="part-0.parquet is missing; re-ingest it"):
        r.is_pose_only("walk")


def test_frames_are_shared_read_only_and_one_id_is_one_recording(built_dataset: Path) -> None:
    """`frames()` is read once and handed out again: a write into it (a bool column was
    writable) would change what later calls read, so every array is read-only. One id given
    as a string is that recording (not its letters), and an id that is no recording is a
    KeyError naming it, in `load_frames` as in the reader."""
    from egonav_data import load_frames, load_keyframes

    r = DatasetReader(built_dataset)
    f = r.frames("walk")
    for name, a in f.items():
        assert not a.flags.writeable, name
        with pytest.raises(ValueError, match="read-only"):
            a[...] = a
    assert r.frames("walk")["is_keyframe"] is f["is_keyframe"]
    (rid, first, _), *_ = r.iter_panoramas("walk")
    assert rid == "walk" and first[0] == 0
    for load in (load_frames, load_keyframes):
        with pytest.raises(KeyError, match="'walk_99' is not in dataset"):
            load(built_dataset, ["walk_99"])
        one, listed = load(built_dataset, "walk"), load(built_dataset, ["walk"])
        assert len(one["t_ns"]) == len(listed["t_ns"]) > 0


def test_reads_touch_only_the_row_groups_they_need(
    built_dataset: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    md = pq.ParquetFile(built_dataset / "vm/recording_id=walk/part-0.parquet").metadata
    assert md.num_row_groups >= 2
    sizes = [md.row_group(g).num_rows for g in range(md.num_row_groups)]
    seen: list[list[int]] = []
    real_read = pq.ParquetFile.read_row_groups

    def spy(self: pq.ParquetFile, groups: list[int], *a: object, **k: object) -> pa.Table:
        seen.append(list(groups))
        return real_read(self, groups, *a, **k)

    monkeypatch.setattr(pq.ParquetFile, "read_row_groups", spy)
    r = DatasetReader(built_dataset)
    r.panorama("walk", sizes[0] + 1)  # in the second group
    r.panorama("walk", 0)
    assert seen == [[1], [0]]


def test_panoramas_are_read_only_views_without_a_copy(built_dataset: Path) -> None:
    r = DatasetReader(built_dataset)
    batches = list(r.iter_panoramas(["walk"]))
    n = len(r.frames("walk")["t_ns"])
    assert sum(len(b[1]) for b in batches) == n
    rid, fi, panos = batches[0]
    assert rid == "walk" and fi[0] == 0 and panos.shape[1:] == (5, 180, 360)
    assert not panos.flags.writeable and panos.base is not None  # a view of Arrow's buffer
    np.testing.assert_array_equal(panos[5], r.panorama("walk", int(fi[5])))
    everything = np.concatenate([b[2] for b in batches])
    np.testing.assert_array_equal(everything, r.panoramas("walk"))


def test_vm_rows_that_do_not_match_the_frames_are_refused(
    built_dataset: Path, tmp_path: Path
) -> None:
    root = copy_dataset(built_dataset, tmp_path / "ds")
    path = root / "vm/recording_id=walk/part-0.parquet"
    table = pq.read_table(path)
    pq.write_table(table.slice(0, table.num_rows - 1), path)  # a frame short
    with pytest.raises(DatasetError, match=f"{table.num_rows - 1} panoramas for"):
        DatasetReader(root).panorama("walk", 0)
    t_ns = table.column("t_ns").to_numpy().copy()
    t_ns[7] += 1
    pq.write_table(table.set_column(1, "t_ns", pa.array(t_ns)), path)
    with pytest.raises(DatasetError, match="row 7 has t_ns"):
        DatasetReader(root).panorama("walk", 0)


def test_panoramas_of_old_frames_are_never_handed_back(built_dataset: Path, tmp_path: Path) -> None:
    """A re-ingest with another world-up changes the poses but not the times: the panoramas
    built from the old poses must not be read as if they were the new ones."""
    root = copy_dataset(built_dataset, tmp_path / "ds")
    source = Path(DatasetReader(root).marker("walk")["source"])
    from egonav_data import IngestConfig

    report = ingest([source], root, IngestConfig(world_up="x", world_up_check="warn"), force=True)
    assert report.ok, report.summary()
    with pytest.raises(DatasetError, match="egonav-build-vm"):
        DatasetReader(root).panorama("walk", 0)


def test_recordings_are_listed_by_split(built_dataset: Path) -> None:
    r = DatasetReader(built_dataset)
    assert r.recordings() == ["rec_0001", "walk"]
    assert r.recordings("train") == ["walk"]
    assert r.recordings("test") == ["rec_0001"]
    assert r.recordings("val") == [] and r.recordings(None) == []
    assert r.split("walk") == "train"
    with pytest.raises(DatasetError, match="unknown split 'training'"):
        r.recordings("training")


@pytest.mark.parametrize(
    ("name", "safe"),
    [
        ("0001", "rec_0001"),
        ("1e5", "rec_1e5"),
        ("2024-05-03", "rec_2024-05-03"),
        ("nan", "rec_nan"),
        ("True", "rec_True"),
        ("walk_0001", "walk_0001"),
        ("rosbag2_2024_05_03-10_00_00", "rosbag2_2024_05_03-10_00_00"),
    ],
)
def test_ids_that_readers_would_take_for_numbers_get_a_prefix(name: str, safe: str) -> None:
    assert typed_safe_id(name) == safe


@pytest.mark.parametrize("table", ["frames", "keyframes", "vm"])
def test_other_tools_read_every_table_as_it_is(built_dataset: Path, table: str) -> None:
    import duckdb
    import pandas as pd
    import polars as pl

    r = DatasetReader(built_dataset)
    counts = {
        rid: len(r.frames(rid)["t_ns"]) if table != "keyframes" else len(r.keyframes(rid)["t_ns"])
        for rid in r.recordings()
    }
    folder = built_dataset / table

    def check(ids: list[object]) -> None:
        got = {str(i): ids.count(i) for i in set(ids)}
        assert got == counts, (got, counts)
        assert all(isinstance(i, str) for i in ids)

    check(pq.read_table(folder).column("recording_id").to_pylist())
    check([str(x) for x in pd.read_parquet(folder)["recording_id"].tolist()])
    assert str(pd.read_parquet(folder)["recording_id"].iloc[0]) in counts
    rows = duckdb.sql(
        f"SELECT recording_id FROM read_parquet('{folder}/*/*.parquet', hive_partitioning = true)"
    ).fetchall()
    check([row[0] for row in rows])
    check(pl.scan_parquet(folder).select("recording_id").collect()["recording_id"].to_list())
    if table == "frames":
        q = pl.scan_parquet(folder).filter(pl.col("recording_id") == "rec_0001")
        assert q.select(pl.len()).collect().item() == counts["rec_0001"]


def test_panoramas_read_from_several_threads_at_once(built_dataset: Path) -> None:
    """The VAE stage prefetches batches on threads through one reader: each read gives the
    same panoramas as one thread would. One Parquet file shared by the threads failed
    ("ReadRangeCache did not find matching cache entry") or crashed the process."""
    from concurrent.futures import ThreadPoolExecutor

    r = DatasetReader(built_dataset)
    n = len(r.frames("walk")["t_ns"])
    picks = [np.random.default_rng(i).integers(0, n, 12) for i in range(800)]
    want = DatasetReader(built_dataset)
    with ThreadPoolExecutor(4) as pool:
        got = list(pool.map(lambda p: r.panoramas("walk", p), picks))
    for p, g in zip(picks[::50], got[::50], strict=True):
        np.testing.assert_array_equal(g, want.panoramas("walk", p))
    assert all(g.shape == (12, 5, 180, 360) for g in got)
