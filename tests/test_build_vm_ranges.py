"""One recording, several workers: build-vm splits its frames into ranges that the workers
render side by side, and merges them into the table a single build writes. Checked against
a one-worker build of the same dataset, row group by row group; stopped by Ctrl-C; and with
a range that fails."""

from __future__ import annotations

import shutil
import signal
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from egonav_data import ingest
from egonav_data.pipeline.build_vm import MIN_RANGE_S, VM_BATCH, VmConfig, _ranges, build_vm
from egonav_data.store import TMP_PREFIX, Dataset
from egonav_data.synth import SynthConfig, write_synthetic_recording

from .test_interrupts import assert_stopped_cleanly, interrupt, temporaries

LONG = SynthConfig(duration_s=45.0, width=64, height=48, rgbd_hz=10.0, pose_hz=100.0, seed=4)
"""45 s: two ranges of at least MIN_RANGE_S for two workers."""
CFG = VmConfig(segmenter="geometric")


@pytest.fixture(scope="module")
def ingested(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("long")
    rec = folder / "walk.mcap"
    write_synthetic_recording(rec, LONG)
    assert ingest([rec], folder / "ds").ok
    return folder / "ds"


@pytest.fixture(scope="module")
def one_worker(ingested: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("one") / "ds"
    shutil.copytree(ingested, out)
    report = build_vm(out, CFG, workers=1)
    assert report.ok and "merge" not in report.recordings[0].stages
    return out


def _vm(ds: Path) -> pq.ParquetFile:
    return pq.ParquetFile(Dataset.open(ds).table_path("vm", "walk"))


def assert_same_build(got: Path, want: Path) -> None:
    a, b = _vm(got), _vm(want)
    assert a.metadata.num_rows == b.metadata.num_rows == round(LONG.duration_s * 20) + 1
    groups = [a.metadata.row_group(g).num_rows for g in range(a.metadata.num_row_groups)]
    assert groups == [b.metadata.row_group(g).num_rows for g in range(b.metadata.num_row_groups)]
    assert a.read().equals(b.read())  # frame_index, t_ns and every panorama's bytes
    ka = pq.read_table(Dataset.open(got).table_path("keyframes", "walk"))
    kb = pq.read_table(Dataset.open(want).table_path("keyframes", "walk"))
    assert ka.equals(kb)  # the labels of every keyframe, once each
    ma, mb = Dataset.open(got).marker("walk")["vm"], Dataset.open(want).marker("walk")["vm"]
    for k in ("config", "frames_sha256", "panoramas", "keyframes_segmented"):
        assert ma[k] == mb[k], k
    assert temporaries(got) == []


def test_ranges_cover_the_frames_on_row_group_bounds() -> None:
    assert _ranges(901, 2) == [(0, 464), (464, 901)]
    assert _ranges(20, 3) == [(0, 16), (16, 20)]
    for n, k in ((901, 2), (5000, 7), (16, 4)):
        r = _ranges(n, k)
        assert r[0][0] == 0 and r[-1][1] == n and len(r) <= k
        assert all(a % VM_BATCH == 0 and b > a for a, b in r)
        assert all(r[i][1] == r[i + 1][0] for i in range(len(r) - 1))


def test_two_workers_on_one_recording_write_what_one_writes(
    ingested: Path, one_worker: Path, tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    shutil.copytree(ingested, out)
    report = build_vm(out, CFG, workers=2)
    (r,) = report.recordings
    assert r.status == "done" and "merge" in r.stages, r
    assert LONG.duration_s >= 2 * MIN_RANGE_S
    assert_same_build(out, one_worker)
    again = build_vm(out, CFG, workers=2)
    assert again.recordings[0].status == "skipped"


def test_a_range_that_fails_fails_its_recording_and_leaves_nothing(
    ingested: Path, tmp_path: Path
) -> None:
    """The last keyframe's depth image is not a PNG: the second range fails, so the
    recording fails with that reason, and neither the first range's file nor a vm table is
    left."""
    out = tmp_path / "ds"
    shutil.copytree(ingested, out)
    path = Dataset.open(out).table_path("keyframes", "walk")
    kf = pq.read_table(path)
    depth = kf.column("depth_png_mm").to_pylist()
    depth[-1] = b"not a png"
    i = kf.schema.get_field_index("depth_png_mm")
    pq.write_table(kf.set_column(i, "depth_png_mm", pa.array(depth, pa.binary())), path)
    single = tmp_path / "single"
    shutil.copytree(out, single)
    (whole,) = build_vm(single, CFG, workers=1).recordings
    (r,) = build_vm(out, CFG, workers=2).recordings
    assert whole.status == r.status == "failed"
    assert r.reason == whole.reason and "keyframe" in r.reason, r.reason
    assert temporaries(out) == []
    assert not (out / "vm").exists() or not any((out / "vm").iterdir())
    assert "vm" not in (Dataset.open(out).marker("walk") or {})


def test_interrupted_ranges_stop_cleanly_and_a_rerun_finishes(
    ingested: Path, one_worker: Path, tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    shutil.copytree(ingested, out)
    args = ["build_vm", str(out), "--segmenter", "geometric", "-q", "--workers", "2"]
    started = (out, f"vm/*/{TMP_PREFIX}range-*")
    stopped = interrupt(args, signal.SIGINT, True, started, "-")
    assert_stopped_cleanly(stopped, "egonav-build-vm", 2, out)
    assert "vm" not in (Dataset.open(out).marker("walk") or {})
    assert build_vm(out, CFG, workers=2).ok
    assert_same_build(out, one_worker)
    np.testing.assert_array_equal(_vm(out).read().column("frame_index").to_numpy(), np.arange(901))
