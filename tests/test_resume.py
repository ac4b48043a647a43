"""Resumable ingest and atomic writes (SPEC §4, §7): re-runs skip, killed runs finish cleanly,
shards split the work, parallel workers give the same dataset."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from egonav_cli.ingest import main

from egonav_data.config import IngestConfig
from egonav_data.errors import ConfigError
from egonav_data.pipeline.ingest import ingest
from egonav_data.store import TMP_PREFIX, Dataset
from egonav_data.synth import SynthConfig, write_synthetic_recording

ROOT = Path(__file__).resolve().parents[1]
SMALL = SynthConfig(duration_s=3.0, width=96, height=64, rgbd_hz=10.0, pose_hz=100.0)
N_RECORDINGS = 6
CLI = "from egonav_cli.ingest import main; main()"

# Runs the CLI and SIGKILLs itself at the n-th time it reaches a point of the write path, so
# that a kill lands exactly between two steps (argv: POINT N SOURCES... -o DATASET).
KILL_AT = r"""
import os, signal, sys
from pathlib import Path
import pyarrow.parquet as pq

point, nth = sys.argv[1], int(sys.argv[2])
del sys.argv[1:3]
hits = [0]

def reached():
    hits[0] += 1
    if hits[0] == nth:
        os.kill(os.getpid(), signal.SIGKILL)

real_replace = os.replace
def replace(src, dst, *args, **kwargs):
    d = Path(dst)
    if (
        (point == "frames-rename" and d.parent.parent.name == "frames")
        or (point == "keyframes-rename" and d.parent.parent.name == "keyframes")
        or (point == "marker-rename" and d.parent.name == "recordings")
    ):
        reached()
    return real_replace(src, dst, *args, **kwargs)
os.replace = replace

real_write = pq.write_table
def write_table(table, where, *args, **kwargs):
    out = real_write(table, where, *args, **kwargs)
    w = Path(str(where))
    if point == "frames-written" and w.parent.parent.name == "frames":
        reached()
    return out
pq.write_table = write_table

from egonav_cli.ingest import main
main()
"""


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def sources(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Six small synthetic walks (3 s, 96x64 RGB-D at 10 Hz, odometry at 100 Hz)."""
    folder = tmp_path_factory.mktemp("sources")
    paths = []
    for seed in range(N_RECORDINGS):
        p = folder / f"walk{seed}.mcap"
        write_synthetic_recording(p, dataclasses.replace(SMALL, seed=seed))
        paths.append(p)
    return paths


@pytest.fixture(scope="module")
def reference(sources: list[Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A clean, uninterrupted run over the sources."""
    out = tmp_path_factory.mktemp("reference") / "ds"
    report = ingest(sources, out)
    assert report.ok, report.summary()
    assert [r.status for r in report.recordings] == ["done"] * N_RECORDINGS
    return out


# --------------------------------------------------------------------------- checks
def part(root: Path, table: str, rid: str) -> pa.Table:
    return pq.read_table(root / table / f"recording_id={rid}" / "part-0.parquet")


def temporaries(root: Path) -> list[str]:
    return sorted(
        str(p.relative_to(root)) for p in root.rglob("*") if p.name.startswith(TMP_PREFIX)
    )


def assert_matches_reference(out: Path, ref: Path) -> None:
    """Same recordings, same frames and keyframes as the clean run; no leftovers."""
    ds, rds = Dataset.open(out), Dataset.open(ref)
    ids = rds.recording_ids()
    assert len(ids) == N_RECORDINGS
    assert ds.recording_ids() == ids
    total = 0
    for rid in ids:
        frames, rframes = part(out, "frames", rid), part(ref, "frames", rid)
        fi = frames.column("frame_index").to_numpy()
        assert np.unique(fi).size == fi.size, f"{rid}: duplicate frame_index"
        np.testing.assert_array_equal(fi, np.arange(fi.size))
        assert frames.num_rows == rframes.num_rows, rid
        assert frames.equals(rframes), rid
        kf, rkf = part(out, "keyframes", rid), part(ref, "keyframes", rid)
        assert kf.num_rows == rkf.num_rows, rid
        for col in ("keyframe_index", "frame_index", "t_ns", "T_world_camera", "depth_png_mm"):
            assert kf.column(col).equals(rkf.column(col)), (rid, col)
        marker = ds.marker(rid)
        assert marker is not None and marker["status"] == "done"
        assert marker["counts"]["frames"] == frames.num_rows
        assert marker["counts"]["keyframes"] == kf.num_rows
        total += frames.num_rows
    assert temporaries(out) == []
    whole = pads.dataset(out / "frames", format="parquet", partitioning="hive")
    assert whole.count_rows() == total
    table = whole.to_table(columns=["recording_id", "frame_index"])
    assert sorted(set(table.column("recording_id").to_pylist())) == ids
    kfs = pads.dataset(out / "keyframes", format="parquet", partitioning="hive")
    assert kfs.count_rows() == sum(part(ref, "keyframes", rid).num_rows for rid in ids)


def markers_done(out: Path) -> int:
    folder = out / "meta" / "recordings"
    return len(list(folder.glob("*.json"))) if folder.is_dir() else 0


def cli_args(sources: list[Path], out: Path, *more: str) -> list[str]:
    return [*(str(s) for s in sources), "-o", str(out), "-q", *more]


def run_cli(args: list[str], script: str = CLI, *pre: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", script, *pre, *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )


# --------------------------------------------------------------------------- re-runs
def test_rerun_skips_force_redoes_config_change_redoes(sources: list[Path], tmp_path: Path) -> None:
    srcs = sources[:2]
    out = tmp_path / "ds"
    first = ingest(srcs, out)
    assert [r.status for r in first.recordings] == ["done", "done"]
    counts = {r.recording_id: (r.frames, r.keyframes) for r in first.recordings}

    again = ingest(srcs, out)
    assert [r.status for r in again.recordings] == ["skipped", "skipped"]
    assert {r.recording_id: (r.frames, r.keyframes) for r in again.recordings} == counts
    assert again.ok

    forced = ingest(srcs, out, force=True)
    assert [r.status for r in forced.recordings] == ["done", "done"]
    assert {r.recording_id: (r.frames, r.keyframes) for r in forced.recordings} == counts
    ds = Dataset.open(out)
    for rid, (n, _) in counts.items():
        fi = part(out, "frames", rid).column("frame_index").to_numpy()
        assert fi.size == n and np.unique(fi).size == n

    changed = IngestConfig(keyframe_distance_m=0.4)
    redone = ingest(srcs, out, changed)
    assert [r.status for r in redone.recordings] == ["done", "done"]
    for r in redone.recordings:
        assert r.frames == counts[r.recording_id][0]
        assert r.keyframes > counts[r.recording_id][1]  # keyframes every 0.4 m, not 1 m
        marker = ds.marker(r.recording_id)
        assert marker is not None
        assert marker["config_hash"] == changed.hash() != IngestConfig().hash()
        assert marker["config"]["keyframe_distance_m"] == 0.4
        assert part(out, "keyframes", r.recording_id).num_rows == r.keyframes

    assert [r.status for r in ingest(srcs, out, changed).recordings] == ["skipped", "skipped"]
    assert [r.status for r in ingest(srcs, out).recordings] == ["done", "done"]
    assert temporaries(out) == []


def test_changed_source_is_redone(sources: list[Path], tmp_path: Path) -> None:
    src = tmp_path / "walk.mcap"
    src.write_bytes(sources[0].read_bytes())
    out = tmp_path / "ds"
    assert ingest([src], out).recordings[0].status == "done"
    assert ingest([src], out).recordings[0].status == "skipped"
    src.write_bytes(sources[1].read_bytes())  # same name, other content
    (r,) = ingest([src], out).recordings
    assert r.status == "done"
    assert part(out, "frames", "walk").equals(part(_single(sources[1], tmp_path), "frames", "walk"))


def _single(src: Path, tmp_path: Path) -> Path:
    """`src` ingested alone under the id `walk`."""
    copy = tmp_path / "single" / "walk.mcap"
    copy.parent.mkdir()
    copy.write_bytes(src.read_bytes())
    out = tmp_path / "single_ds"
    assert ingest([copy], out).ok
    return out


# --------------------------------------------------------------------------- killed runs
def test_killed_run_is_finished_by_the_next(
    sources: list[Path], reference: Path, tmp_path: Path
) -> None:
    """A real process, SIGKILLed after some recordings are done and before all; then again."""
    out = tmp_path / "ds"
    killed_midway = 0
    for _ in range(3):
        before = markers_done(out)
        if before >= N_RECORDINGS - 1:
            break
        proc = subprocess.Popen(
            [sys.executable, "-c", CLI, *cli_args(sources, out)],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 60
        while proc.poll() is None and markers_done(out) <= before:
            assert time.monotonic() < deadline, "ingest made no progress"
            time.sleep(0.001)
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
        rc = proc.wait(timeout=30)
        if rc == -signal.SIGKILL and markers_done(out) < N_RECORDINGS:
            killed_midway += 1
    assert killed_midway >= 1, "every run finished before it could be killed"
    assert markers_done(out) < N_RECORDINGS

    final = run_cli(cli_args(sources, out, "--report", str(tmp_path / "report.json")))
    assert final.returncode == 0, final.stderr
    report = json.loads((tmp_path / "report.json").read_text())
    statuses = [r["status"] for r in report["recordings"]]
    assert set(statuses) <= {"done", "skipped"} and len(statuses) == N_RECORDINGS
    assert_matches_reference(out, reference)


@pytest.mark.parametrize(
    ("point", "nth"),
    [
        ("frames-written", 2),  # frames of the 2nd recording in a temporary, nothing renamed
        ("keyframes-rename", 2),  # both temporaries whole, neither renamed
        ("frames-rename", 3),  # keyframes renamed, frames not, marker gone
        ("marker-rename", 4),  # tables in place, marker still a temporary
    ],
)
def test_kill_between_write_steps(
    point: str, nth: int, sources: list[Path], reference: Path, tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    killed = run_cli(cli_args(sources, out), KILL_AT, point, str(nth))
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert markers_done(out) == nth - 1
    final = run_cli(cli_args(sources, out))
    assert final.returncode == 0, final.stderr
    assert_matches_reference(out, reference)


def test_kill_during_forced_redo(sources: list[Path], reference: Path, tmp_path: Path) -> None:
    """`--force` killed while rewriting a recording that was done; a plain re-run then finishes
    with nothing left over."""
    out = tmp_path / "ds"
    assert ingest(sources, out).ok
    killed = run_cli(cli_args(sources, out, "--force"), KILL_AT, "frames-written", "1")
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    final = run_cli(cli_args(sources, out))
    assert final.returncode == 0, final.stderr
    assert_matches_reference(out, reference)


# --------------------------------------------------------------------------- shards, workers
def test_shards_cover_every_recording_once(
    sources: list[Path], reference: Path, tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    runner = CliRunner()
    did: list[set[str]] = []
    for shard in ("0/2", "1/2"):
        rep = tmp_path / f"report-{shard[0]}.json"
        result = runner.invoke(main, cli_args(sources, out, "--shard", shard, "--report", str(rep)))
        assert result.exit_code == 0, result.output
        recs = json.loads(rep.read_text())["recordings"]
        assert all(r["status"] == "done" for r in recs)
        did.append({r["recording_id"] for r in recs})
    assert did[0] and did[1]
    assert not did[0] & did[1]
    assert did[0] | did[1] == {s.stem for s in sources}
    assert len(did[0]) + len(did[1]) == N_RECORDINGS
    assert_matches_reference(out, reference)


def test_shards_name_each_unreadable_file_once(sources: list[Path], tmp_path: Path) -> None:
    """A folder with three files that are no recordings: across the shards of one batch,
    each is reported once (every shard scans the same folder)."""
    folder = tmp_path / "in"
    folder.mkdir()
    for p in sources[:2]:
        (folder / p.name).symlink_to(p)
    for name in ("junk.bag", "empty.mcap", "notes.db3"):
        (folder / name).write_bytes(b"" if name == "empty.mcap" else b"not a recording")
    named: list[str] = []
    for shard in ("0/2", "1/2"):
        report = ingest([folder], tmp_path / "ds", shard=shard)
        named += [Path(r.source).name for r in report.recordings if r.status == "failed"]
    assert sorted(named) == ["empty.mcap", "junk.bag", "notes.db3"]


@pytest.mark.parametrize("bad", ["2/2", "x", "1/0", "-1/2", "1"])
def test_bad_shard_is_a_usage_error(bad: str, sources: list[Path], tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="--shard"):
        ingest(sources[:1], tmp_path / "api", shard=bad)
    result = CliRunner().invoke(main, cli_args(sources[:1], tmp_path / "cli", "--shard", bad))
    assert result.exit_code == 2
    assert "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "--shard" in lines[0] and repr(bad) in lines[0]


def test_bad_shard_writes_nothing(sources: list[Path], tmp_path: Path) -> None:
    """A bad invocation is refused before the output folder is made."""
    out = tmp_path / "ds"
    with pytest.raises(ConfigError):
        ingest(sources[:1], out, shard="2/2")
    assert not out.exists()


def test_two_workers_give_the_same_dataset(
    sources: list[Path], reference: Path, tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    report = ingest(sources, out, workers=2)
    assert report.ok, report.summary()
    assert [r.status for r in report.recordings] == ["done"] * N_RECORDINGS
    assert [r.recording_id for r in report.recordings] == [s.stem for s in sources]
    ref_counts = {
        rid: m["counts"]["frames"] for rid, m in Dataset.open(reference).markers().items()
    }
    assert {r.recording_id: r.frames for r in report.recordings} == ref_counts
    assert_matches_reference(out, reference)


def _update_info_many(root: str, prefix: str, n: int) -> None:
    ds = Dataset.open(root)
    for k in range(n):
        ds.update_info({f"{prefix}{k}": k})


def test_two_processes_updating_info_keep_both_their_entries(tmp_path: Path) -> None:
    """meta/info.json is read, changed and rewritten: two processes at it at once (two
    shards finishing, an ingest beside a build-vm) lose each other's entries unless the
    rewrite is locked."""
    import multiprocessing as mp

    root = tmp_path / "ds"
    Dataset.create_or_open(root, IngestConfig().to_dict(), IngestConfig().fps)
    ctx = mp.get_context("fork")
    procs = [ctx.Process(target=_update_info_many, args=(str(root), p, 150)) for p in "ab"]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    info = Dataset.open(root).info
    assert {f"{p}{k}" for p in "ab" for k in range(150)} <= info.keys()
    assert not (root / "meta" / "locks").exists()  # nothing left behind
