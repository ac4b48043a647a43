"""Each recording's split in its marker: from the synthetic sidecar, or `--split`; a change of
split on a recording already done rewrites the marker alone."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import pytest
from click.testing import CliRunner
from egonav_cli.ingest import main as ingest_main

from egonav_data import Dataset, IngestConfig, ingest
from egonav_data.config import check_split
from egonav_data.errors import ConfigError
from egonav_data.synth import write_synthetic_recording

from .conftest import TINY, real

ETH = ("ethucy", "eth", "test", "biwi_eth.txt")


@pytest.fixture(scope="module")
def val_walk(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("val") / "walk_val.mcap"
    write_synthetic_recording(path, replace(TINY, split="val"))
    return path


def _marker(out: Path) -> dict:
    ds = Dataset.open(out)
    (rid,) = ds.recording_ids()
    m = ds.marker(rid)
    assert m is not None
    return m


def test_synthetic_recordings_take_the_sidecars_split(val_walk: Path, tmp_path: Path) -> None:
    assert json.loads(Path(str(val_walk) + ".json").read_text())["split"] == "val"
    r = ingest([val_walk], tmp_path / "ds")
    assert r.ok and r.recordings[0].split == "val"
    m = _marker(tmp_path / "ds")
    assert m["split"] == "val" and m["split_from"] == "sidecar"


def test_other_recordings_have_none_unless_asked(tmp_path: Path) -> None:
    src = real(*ETH)
    assert ingest([src], tmp_path / "a").ok
    assert _marker(tmp_path / "a")["split"] is None
    r = CliRunner().invoke(ingest_main, [str(src), "-o", str(tmp_path / "b"), "--split", "TEST"])
    assert r.exit_code == 0, r.output
    assert _marker(tmp_path / "b")["split"] == "test"


def test_an_unknown_split_is_refused_with_the_names(tmp_path: Path) -> None:
    src = real(*ETH)
    r = CliRunner().invoke(ingest_main, [str(src), "-o", str(tmp_path / "ds"), "--split", "dev"])
    assert r.exit_code == 2
    assert "'dev' is not one of" in r.output and "train" in r.output
    with pytest.raises(ConfigError, match="unknown split 'training'.*train, val, test"):
        ingest([src], tmp_path / "ds", split="training")
    assert not (tmp_path / "ds" / "meta" / "recordings").exists()
    assert check_split("none") is None and check_split(" Val ") == "val"


def test_a_new_split_rewrites_the_marker_without_reading_the_recording(
    val_walk: Path, tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    assert ingest([val_walk], out).ok
    ds = Dataset.open(out)
    rid = ds.recording_ids()[0]
    frames = ds.table_path("frames", rid)
    stat = frames.stat()
    first = _marker(out)

    r = ingest([val_walk], out, split="test")
    rec = r.recordings[0]
    assert rec.status == "skipped" and rec.split == "test"
    assert any("split set to test (was val)" in w for w in rec.warnings)
    assert "split set to test" in r.summary()
    m = _marker(out)
    assert m["split"] == "test" and m["split_from"] == "option"
    # nothing else changed: same frames file, same run recorded
    assert frames.stat().st_ino == stat.st_ino and frames.stat().st_mtime_ns == stat.st_mtime_ns
    assert m["ingested_unix_s"] == first["ingested_unix_s"]
    assert m["config_hash"] == first["config_hash"]

    # asked for once, it stands: a later run without --split (even a forced one) keeps it
    assert ingest([val_walk], out).recordings[0].status == "skipped"
    assert _marker(out)["split"] == "test"
    forced = ingest([val_walk], out, force=True).recordings[0]
    assert forced.status == "done" and forced.split == "test"
    assert _marker(out)["split"] == "test"
    # an explicit split over the sidecar's says so; `none` clears it
    again = ingest([val_walk], out, split="train", force=True).recordings[0]
    assert any("over the sidecar's 'val'" in w for w in again.warnings)
    assert ingest([val_walk], out, split="none").recordings[0].status == "skipped"
    assert _marker(out)["split"] is None


def test_the_split_survives_build_vm(val_walk: Path, tmp_path: Path) -> None:
    from egonav_data.pipeline.build_vm import VmConfig, build_vm

    out = tmp_path / "ds"
    assert ingest([val_walk], out, split="test").ok
    assert build_vm(out, VmConfig(segmenter="groundtruth")).ok
    m = _marker(out)
    assert m["split"] == "test" and "vm" in m


def test_a_bad_split_in_a_sidecar_fails_that_recording(val_walk: Path, tmp_path: Path) -> None:
    src = tmp_path / "odd.mcap"
    shutil.copy(val_walk, src)
    Path(str(src) + ".json").write_text(json.dumps({"split": "validation"}))
    r = ingest([src], tmp_path / "ds", IngestConfig())
    rec = r.recordings[0]
    assert rec.status == "failed"
    assert "odd.mcap.json" in rec.reason and "unknown split 'validation'" in rec.reason
    # even with a split asked for: a sidecar that says something wrong is not passed over
    assert ingest([src], tmp_path / "ds", split="val").recordings[0].status == "failed"
