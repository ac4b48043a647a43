"""A re-ingest replaces a recording's panoramas and labels with nothing: they were built from
the old frames. Tried as a new user would, through the command lines."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from click.testing import CliRunner
from egonav_cli.build_vm import main as build_vm_main
from egonav_cli.ingest import main as ingest_main

from egonav_data import Dataset, load_frames

from .conftest import snapshot


def _vm_built(ds: Dataset, rid: str) -> None:
    r = CliRunner().invoke(build_vm_main, [str(ds.root), "--segmenter", "groundtruth"])
    assert r.exit_code == 0, r.output
    assert ds.table_path("vm", rid).exists()
    marker = ds.marker(rid)
    assert marker is not None and marker.get("vm", {}).get("panoramas", 0) > 0
    labels = pq.read_table(ds.table_path("keyframes", rid), columns=["semantic_png"])
    assert labels.column("semantic_png").null_count == 0


def _no_vm_left(ds: Dataset, rid: str) -> None:
    assert not ds.table_path("vm", rid).parent.exists()  # the partition, not just its file
    assert not (ds.root / "vm").exists()  # the only recording: vm/ itself is gone
    marker = ds.marker(rid)
    assert marker is not None and marker["status"] == "done"
    assert "vm" not in marker
    labels = pq.read_table(ds.table_path("keyframes", rid), columns=["semantic_png", "segmenter"])
    assert labels.num_rows > 0
    assert labels.column("semantic_png").null_count == labels.num_rows
    assert labels.column("segmenter").null_count == labels.num_rows


def test_force_reingest_with_another_world_up_drops_the_old_panoramas(
    tiny_mcap: Path, tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    r = CliRunner().invoke(ingest_main, [str(tiny_mcap), "-o", str(out), "-q"])
    assert r.exit_code == 0, r.output
    ds = Dataset.open(out)
    (rid,) = ds.recording_ids()
    before = load_frames(ds)["position_m"]
    _vm_built(ds, rid)

    r = CliRunner().invoke(
        ingest_main,
        [
            str(tiny_mcap),
            "-o",
            str(out),
            "-q",
            "--force",
            "--world-up",
            "-y",
            "--set",
            "world_up_check=warn",
        ],
    )
    assert r.exit_code == 0, r.output
    after = load_frames(ds)["position_m"]
    assert not np.allclose(before, after)  # the poses did change
    _no_vm_left(ds, rid)

    # build-vm then builds them afresh from the new frames
    _vm_built(ds, rid)


def test_a_changed_config_without_force_also_drops_them(tiny_mcap: Path, tmp_path: Path) -> None:
    out = tmp_path / "ds"
    assert CliRunner().invoke(ingest_main, [str(tiny_mcap), "-o", str(out), "-q"]).exit_code == 0
    ds = Dataset.open(out)
    (rid,) = ds.recording_ids()
    _vm_built(ds, rid)
    args = ["--world-up", "x", "--set", "world_up_check=warn"]  # a tilted world, on purpose
    r = CliRunner().invoke(ingest_main, [str(tiny_mcap), "-o", str(out), "-q", *args])
    assert r.exit_code == 0 and "1 done" in r.output, r.output
    _no_vm_left(ds, rid)


def test_other_recordings_keep_theirs(tiny_mcap: Path, tmp_path: Path) -> None:
    other = tmp_path / "other.mcap"
    shutil.copy(tiny_mcap, other)
    out = tmp_path / "ds"
    r = CliRunner().invoke(ingest_main, [str(tiny_mcap), str(other), "-o", str(out), "-q"])
    assert r.exit_code == 0, r.output
    ds = Dataset.open(out)
    assert ds.recording_ids() == ["other", "walk"]
    _vm_built(ds, "walk")
    kept = ds.table_path("vm", "other").read_bytes()
    r = CliRunner().invoke(ingest_main, [str(tiny_mcap), "-o", str(out), "-q", "--force"])
    assert r.exit_code == 0, r.output
    assert not ds.table_path("vm", "walk").parent.exists()
    assert ds.table_path("vm", "other").read_bytes() == kept
    assert "vm" in (ds.marker("other") or {})


def test_a_failed_reingest_leaves_frames_and_panoramas_as_they_were(
    tiny_mcap: Path, tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    assert CliRunner().invoke(ingest_main, [str(tiny_mcap), "-o", str(out), "-q"]).exit_code == 0
    ds = Dataset.open(out)
    (rid,) = ds.recording_ids()
    _vm_built(ds, rid)
    before = snapshot(out)
    r = CliRunner().invoke(
        ingest_main,
        [str(tiny_mcap), "-o", str(out), "-q", "--force", "--topic", "depth=/no/such/topic"],
    )
    assert r.exit_code == 1, r.output
    assert snapshot(out) == before  # old frames with their own panoramas, consistent


def test_two_runs_over_one_recording_at_once_both_succeed(tmp_path: Path, tiny_mcap: Path) -> None:
    """Two egonav-ingest processes over the same recording and dataset at the same moment:
    one ingests it, the other waits for it and then finds it done. Without the recording's
    lock, each removed the other's temporaries and one failed (FileNotFoundError on its
    rename). No lock file is left behind."""
    import subprocess
    import sys

    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "egonav_cli.ingest", str(tiny_mcap), "-o", str(out)]
    procs = [
        subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=300)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    said = " ".join(outs)
    assert "1 done" in said and "1 skipped" in said, outs
    ds = Dataset.open(out)
    assert ds.marker("walk")["status"] == "done"
    assert len(load_frames(ds, "walk")["t_ns"]) > 0
    assert not (out / "meta" / "locks").exists()
    assert not [p for p in out.rglob("*") if p.name.startswith(".tmp")]
