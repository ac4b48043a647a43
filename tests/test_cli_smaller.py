"""Smaller promises of the commands: a missing source writes nothing, options a segmenter has
no use for are refused, `meta/info.json` holds a config that made recordings, checks change no
hash, pose-only recordings have nothing to build, the texts cite shipped docs, and keyframe
images come back encoded or decoded, as asked."""

from __future__ import annotations

import importlib
import json
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from egonav_cli.build_vm import main as build_main
from egonav_cli.ingest import main as ingest_main

from egonav_data import DatasetReader, IngestConfig, ingest, load_keyframes
from egonav_data.errors import ConfigError, DatasetError
from egonav_data.pipeline.build_vm import NOTHING_TO_BUILD, VmConfig, build_vm
from egonav_data.store import INFO_PATH, NO_LABEL, Dataset
from egonav_data.synth import SynthConfig, write_synthetic_recording

from .conftest import TINY, real, snapshot

ROOT = Path(__file__).resolve().parents[1]


def error_lines(result: object) -> list[str]:
    return str(getattr(result, "stderr", "")).strip().splitlines()


# --------------------------------------------------------------------------- missing sources
def test_a_missing_source_is_a_usage_error_and_writes_nothing(
    tiny_mcap: Path, tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    missing = tmp_path / "walk_02.mcap"
    for sources in ([missing], [tiny_mcap, missing]):
        r = CliRunner().invoke(ingest_main, [*map(str, sources), "-o", str(out)])
        assert r.exit_code == 2, r.output
        (line,) = error_lines(r)
        assert repr(str(missing)) in line and "does not exist" in line, line
        assert "Traceback" not in r.output
        assert not out.exists()  # not even the dataset folder: the good source waits too


# --------------------------------------------------------------------------- --device
@pytest.mark.parametrize("segmenter", ["geometric", "groundtruth"])
def test_device_is_refused_for_a_segmenter_without_a_model(
    segmenter: str, tiny_mcap: Path, tmp_path: Path
) -> None:
    ds = tmp_path / "ds"
    assert ingest([tiny_mcap], ds).ok
    before = snapshot(ds)
    r = CliRunner().invoke(build_main, [str(ds), "--segmenter", segmenter, "--device", "cuda"])
    assert r.exit_code == 2, r.output
    (line,) = error_lines(r)
    assert "--device cuda" in line and repr(segmenter) in line and "runs no" in line, line
    assert snapshot(ds) == before
    with pytest.raises(ConfigError, match="--device cuda:1 was given"):
        VmConfig(segmenter=segmenter, device="cuda:1")
    # the default, cpu, named or not, is no refusal
    ok = CliRunner().invoke(build_main, [str(ds), "--segmenter", segmenter, "--device", "cpu"])
    assert ok.exit_code == 0, ok.output


# --------------------------------------------------------------------------- meta/info.json
def test_info_json_holds_the_config_of_the_run_that_made_a_recording(
    tiny_mcap: Path, tmp_path: Path
) -> None:
    ds = tmp_path / "ds"
    info = ds / INFO_PATH
    failed = CliRunner().invoke(
        ingest_main, [str(tiny_mcap), "-o", str(ds), "--topic", "pose=/nope"]
    )
    assert failed.exit_code == 1, failed.output
    # the failed run made the folder: its config is there, for a look at what went wrong
    assert json.loads(info.read_text())["config"]["topics"] == {"pose": "/nope"}
    assert Dataset.open(ds).recording_ids() == []

    toml = tmp_path / "ten.toml"
    toml.write_text("[ingest]\nfps = 10.0\n")
    made = CliRunner().invoke(ingest_main, [str(tiny_mcap), "-o", str(ds), "--config", str(toml)])
    assert made.exit_code == 0, made.output
    held = json.loads(info.read_text())
    assert held["config"] == IngestConfig(fps=10.0).to_dict()
    assert held["fps"] == 10.0
    assert Dataset.open(ds).marker("walk")["config_hash"] == IngestConfig(fps=10.0).hash()  # type: ignore[index]

    # a later run with another config adds a recording: the dataset's config stays
    other = tmp_path / "other.mcap"
    shutil.copy(tiny_mcap, other)
    assert CliRunner().invoke(ingest_main, [str(other), "-o", str(ds)]).exit_code == 0
    assert json.loads(info.read_text()) == held


# --------------------------------------------------------------------------- --verify-checksums
def test_verify_checksums_only_checks(tiny_mcap: Path, tmp_path: Path) -> None:
    assert IngestConfig(verify_checksums=True).hash() == IngestConfig().hash()
    assert IngestConfig(jpeg_quality=90).hash() != IngestConfig().hash()
    ds = tmp_path / "ds"
    assert CliRunner().invoke(ingest_main, [str(tiny_mcap), "-o", str(ds)]).exit_code == 0
    before = snapshot(ds)
    report = tmp_path / "report.json"
    r = CliRunner().invoke(
        ingest_main,
        [str(tiny_mcap), "-o", str(ds), "--verify-checksums", "--report", str(report)],
    )
    assert r.exit_code == 0, r.output
    assert [x["status"] for x in json.loads(report.read_text())["recordings"]] == ["skipped"]
    assert snapshot(ds) == before  # not read again, nothing rewritten
    # ingested with the check from the start: the same hash in the marker
    checked = tmp_path / "checked"
    assert ingest([tiny_mcap], checked, IngestConfig(verify_checksums=True)).ok
    assert Dataset.open(checked).marker("walk")["config_hash"] == IngestConfig().hash()  # type: ignore[index]


# --------------------------------------------------------------------------- pose-only recordings
def test_pose_only_recordings_have_nothing_to_build(tiny_mcap: Path, tmp_path: Path) -> None:
    """A real ROS 1 bag of /tf alone (evo's, written by rosbag) beside a synthetic RGB-D walk."""
    bag = real("evo_pose_bags", "tf_example.bag")
    ds = tmp_path / "ds"
    poses = CliRunner().invoke(ingest_main, [str(bag), "-o", str(ds), "--pose-only", "-q"])
    assert poses.exit_code == 0, poses.output
    # nothing but pose-only recordings: nothing at all to build, a bad invocation
    alone = CliRunner().invoke(build_main, [str(ds), "-q"])
    assert alone.exit_code == 2, alone.output
    (line,) = error_lines(alone)
    assert "holds no keyframes" in line and "pose only" in line, line
    assert CliRunner().invoke(ingest_main, [str(tiny_mcap), "-o", str(ds), "-q"]).exit_code == 0
    untouched = snapshot(ds / "keyframes" / "recording_id=tf_example")

    r = CliRunner().invoke(build_main, [str(ds), "--segmenter", "groundtruth", "-q"])
    assert r.exit_code == 0, r.output
    assert "1 done" in r.output and "0 failed" in r.output
    assert "1 with nothing to build" in r.output and "FAILED" not in r.output
    markers = Dataset.open(ds).markers()
    assert "vm" in markers["walk"] and "vm" not in markers["tf_example"]
    assert (ds / "vm" / "recording_id=walk" / "part-0.parquet").exists()
    assert not (ds / "vm" / "recording_id=tf_example").exists()
    assert snapshot(ds / "keyframes" / "recording_id=tf_example") == untouched

    again = build_vm(ds, VmConfig(segmenter="groundtruth"))
    status = {x.recording_id: x.status for x in again.recordings}
    assert status == {"tf_example": NOTHING_TO_BUILD, "walk": "skipped"}
    assert again.ok


# --------------------------------------------------------------------------- the texts
COMMANDS = ["ingest", "build_vm", "synth", "info", "train", "eval", "demo", "bench"]


@pytest.mark.parametrize("name", COMMANDS)
def test_help_cites_our_docs_not_the_spec(name: str) -> None:
    """The contract (SPEC) is not shipped: every --help points to files that are."""
    command = importlib.import_module(f"egonav_cli.{name}").main
    r = CliRunner().invoke(command, ["--help"], terminal_width=200)
    assert r.exit_code == 0, r.output
    assert "SPEC" not in r.output, r.output
    for doc in re.findall(r"docs/[\w.-]+\.md", r.output):
        assert (ROOT / doc).is_file(), f"{name} --help cites {doc}, which does not exist"


def test_readme_and_docs_cite_no_spec_and_only_docs_that_exist() -> None:
    texts = {p: p.read_text() for p in [ROOT / "README.md", *sorted(ROOT.glob("docs/*.md"))]}
    for path, text in texts.items():
        assert "SPEC" not in text, f"{path.name} cites the SPEC, which is not shipped"
        for link in re.findall(r"\]\(((?:docs/)?[\w.-]+\.md)", text):
            target = (path.parent / link) if path.parent.name == "docs" else (ROOT / link)
            assert target.is_file(), f"{path.name} links {link}, which does not exist"


# --------------------------------------------------------------------------- keyframe images
def test_load_keyframes_gives_encoded_bytes_or_decoded_arrays(
    tiny_mcap: Path, tmp_path: Path
) -> None:
    ds = tmp_path / "ds"
    assert ingest([tiny_mcap], ds).ok
    raw = load_keyframes(ds, images=True)
    k = len(raw["t_ns"])
    assert k >= 2
    assert all(isinstance(b, bytes) and b[:2] == b"\xff\xd8" for b in raw["color_jpeg"])  # JPEG
    assert all(b[:8] == b"\x89PNG\r\n\x1a\n" for b in raw["depth_png_mm"])
    assert all(b is None for b in raw["semantic_png"])  # not segmented yet

    got = load_keyframes(ds, decode=True)
    assert not set(got) & {"color_jpeg", "depth_png_mm", "semantic_png"}
    h, w = TINY.height, TINY.width
    assert got["rgb"].shape == (k, h, w, 3) and got["rgb"].dtype == np.uint8
    assert got["depth_m"].shape == (k, h, w) and got["depth_m"].dtype == np.float32
    assert (got["labels"] == NO_LABEL).all()
    np.testing.assert_array_equal(got["t_ns"], raw["t_ns"])
    reader = DatasetReader(ds)
    for i in range(k):
        bgr = cv2.imdecode(np.frombuffer(raw["color_jpeg"][i], np.uint8), cv2.IMREAD_COLOR)
        np.testing.assert_array_equal(got["rgb"][i], bgr[:, :, ::-1])  # RGB, not BGR
        mm = cv2.imdecode(np.frombuffer(raw["depth_png_mm"][i], np.uint8), cv2.IMREAD_UNCHANGED)
        np.testing.assert_allclose(got["depth_m"][i], mm / 1000.0, atol=1e-6)  # m, not mm
        one = reader.keyframe("walk", int(got["keyframe_index"][i]))
        np.testing.assert_array_equal(got["depth_m"][i], one.depth_m)
        np.testing.assert_array_equal(got["groundtruth"][i], one.groundtruth)
    assert (got["depth_m"] > 0).mean() > 0.3

    assert build_vm(ds, VmConfig(segmenter="groundtruth")).ok
    labelled = load_keyframes(ds, decode=True)
    np.testing.assert_array_equal(labelled["labels"], labelled["groundtruth"])
    assert labelled["labels"].max() < 8

    # keyframes of two sizes do not stack: refused with the way out; one at a time works
    small = tmp_path / "small.mcap"
    write_synthetic_recording(small, SynthConfig(duration_s=3.0, width=64, height=48, seed=5))
    assert ingest([small], ds).ok
    with pytest.raises(DatasetError, match="recording_ids"):
        load_keyframes(ds, decode=True)
    assert load_keyframes(ds, ["small"], decode=True)["rgb"].shape[1:] == (48, 64, 3)
