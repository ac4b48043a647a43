"""Bad input: every way a recording or an output folder can be wrong gives a clear, counted answer.

Each test asserts on the values ingest reports (status, the reason naming the problem, the value
and the fix, the drop counts), never only that it ran.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from egonav_cli.ingest import main
from scipy.spatial.transform import Rotation

from egonav_data.config import IngestConfig
from egonav_data.errors import DatasetError
from egonav_data.pipeline.ingest import ingest, ingest_recording
from egonav_data.recording.writers import RecordingWriter
from egonav_data.store.layout import Dataset, load_frames
from egonav_data.synth.recording import (
    BODY_FRAME,
    COLOR_INFO_TOPIC,
    COLOR_TOPIC,
    DEPTH_INFO_TOPIC,
    DEPTH_TOPIC,
    ODOM_TOPIC,
    OPTICAL_FRAME,
    WORLD_FRAME,
    t_body_camera,
)
from egonav_data.types import RecordingReport

START_NS = 1_700_000_000_000_000_000
POSE_HZ = 100
IMAGE_HZ = 10
W, H = 32, 24

Pose = tuple[int, tuple[float, float, float], tuple[float, float, float, float]]


# --------------------------------------------------------------------------- recordings
def walk(seconds: float = 3.0) -> list[Pose]:
    """A gentle curve at 1 m/s, sampled at POSE_HZ: (t_ns, position, quaternion xyzw)."""
    out: list[Pose] = []
    for i in range(round(seconds * POSE_HZ) + 1):
        s = i / POSE_HZ
        yaw = 0.2 * s
        q = Rotation.from_euler("z", yaw).as_quat()
        out.append(
            (
                START_NS + i * 1_000_000_000 // POSE_HZ,
                (s, 0.1 * s * s, 1.2),
                (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
            )
        )
    return out


def pixels(encoding: str) -> np.ndarray:
    """A small image of the given encoding."""
    ramp = np.arange(W * H, dtype=np.uint32).reshape(H, W)
    if encoding in ("rgb8", "bgr8"):
        return np.stack([ramp % 256, (ramp * 3) % 256, (ramp * 7) % 256], axis=2).astype(np.uint8)
    if encoding in ("mono8",) or encoding.startswith("bayer"):
        return (ramp % 256).astype(np.uint8)
    if encoding == "16UC1":
        return (1500 + ramp % 1000).astype(np.uint16)
    if encoding == "32FC1":
        return (1.5 + (ramp % 1000) / 1000).astype(np.float32)
    if encoding == "yuv422":
        return np.zeros((H, W, 2), np.uint8)
    raise AssertionError(f"no test pixels for {encoding}")


def write_rig(
    path: Path,
    poses: list[Pose] | None = None,
    *,
    pose_topics: tuple[str, ...] = (ODOM_TOPIC,),
    pose_type: str = "odometry",
    color: str | None = "rgb8",
    depth: str | None = "16UC1",
    seconds: float = 3.0,
) -> Path:
    """An MCAP of a chest rig: tf_static, camera models, colour and depth, poses in list order.

    `color`/`depth` are image encodings, or None to leave that stream out; `poses` are written
    to every topic of `pose_topics`, as nav_msgs/Odometry or geometry_msgs/PoseStamped.
    """
    poses = walk(seconds) if poses is None else poses
    t_bc = t_body_camera()
    q_bc = Rotation.from_matrix(t_bc[:3, :3]).as_quat()
    with RecordingWriter(path, "mcap") as w:
        m = w.msgs
        if color or depth:
            w.add(
                "/tf_static",
                "tf2_msgs/msg/TFMessage",
                START_NS,
                m.tf(START_NS, [(BODY_FRAME, OPTICAL_FRAME, t_bc[:3, 3], q_bc)]),
            )
        for k in range(round(seconds * IMAGE_HZ) + 1):
            t = START_NS + k * 1_000_000_000 // IMAGE_HZ
            info = m.camera_info(t, OPTICAL_FRAME, W, H, 20.0, 20.0, W / 2, H / 2)
            for enc, topic, info_topic in (
                (color, COLOR_TOPIC, COLOR_INFO_TOPIC),
                (depth, DEPTH_TOPIC, DEPTH_INFO_TOPIC),
            ):
                if enc is None:
                    continue
                w.add(info_topic, "sensor_msgs/msg/CameraInfo", t, info)
                w.add(
                    topic,
                    "sensor_msgs/msg/Image",
                    t,
                    m.image(t, OPTICAL_FRAME, pixels(enc), enc),
                )
        zero = np.zeros(3)
        logged = 0  # poses are logged as they arrive: a stamp that runs back is logged late
        for t, p, q in poses:
            logged = max(logged, t)
            for topic in pose_topics:
                if pose_type == "odometry":
                    msg = m.odometry(
                        t, WORLD_FRAME, BODY_FRAME, np.array(p), np.array(q), zero, zero
                    )
                    w.add(topic, "nav_msgs/msg/Odometry", t, msg, log_time_ns=logged)
                else:
                    msg = m.pose_stamped(t, WORLD_FRAME, np.array(p), np.array(q))
                    w.add(topic, "geometry_msgs/msg/PoseStamped", t, msg, log_time_ns=logged)
    return path


def one(path: Path, out: Path, config: IngestConfig | None = None) -> RecordingReport:
    report = ingest([path], out, config)
    assert len(report.recordings) == 1, report.summary()
    return report.recordings[0]


def frames_of(out: Path) -> dict[str, np.ndarray]:
    return load_frames(out)


def snapshot(root: Path) -> dict[str, bytes | None]:
    """Every path under `root` and the bytes of every file."""
    return {
        str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None)
        for p in sorted(root.rglob("*"))
    }


@pytest.fixture(scope="module")
def clean_rig(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, np.ndarray]]:
    """The unspoilt rig recording and the frames it gives: the reference for the spoilt ones."""
    folder = tmp_path_factory.mktemp("clean")
    path = write_rig(folder / "clean.mcap")
    r = one(path, folder / "ds")
    assert r.status == "done", r.reason
    assert r.dropped.total() == 0
    assert r.frames == 61 and r.keyframes >= 2
    return path, frames_of(folder / "ds")


def assert_same_frames(got: dict[str, np.ndarray], ref: dict[str, np.ndarray]) -> None:
    assert got["t_ns"].shape == ref["t_ns"].shape
    np.testing.assert_array_equal(got["t_ns"], ref["t_ns"])
    np.testing.assert_allclose(got["position_m"], ref["position_m"], atol=1e-9)
    np.testing.assert_allclose(got["orientation_xyzw"], ref["orientation_xyzw"], atol=1e-9)


def said(texts: list[str], root: Path) -> list[str]:
    """Messages with the temporary folder's name blanked, so that words in a test's own folder
    name (pytest names it after the test) cannot satisfy a check."""
    return [t.replace(str(root), "<tmp>") for t in texts]


def cut(src: Path, dst: Path, fraction: float) -> Path:
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * fraction)])
    return dst


def spoil(src: Path, dst: Path, fraction: float, n: int = 2000, seed: int = 1) -> Path:
    data = bytearray(src.read_bytes())
    at = int(len(data) * fraction)
    data[at : at + n] = np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes()
    dst.write_bytes(bytes(data))
    return dst


# --------------------------------------------------------------------------- missing, unknown
def test_missing_path_fails_with_does_not_exist(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere" / "walk.mcap"
    report = ingest([missing], tmp_path / "ds")
    assert not report.ok
    (r,) = report.recordings
    assert r.status == "failed"
    assert "does not exist" in r.reason
    assert str(missing) in r.reason
    assert r.frames == 0
    assert not (tmp_path / "ds").exists()  # nothing readable: no dataset folder made for it


def test_missing_path_cli_exits_2_with_one_line(tmp_path: Path) -> None:
    missing = tmp_path / "walk.mcap"
    result = CliRunner().invoke(main, [str(missing), "-o", str(tmp_path / "ds")])
    assert result.exit_code == 2
    assert isinstance(result.exception, SystemExit)
    assert "Traceback" not in result.output
    problem = [line for line in result.output.splitlines() if "does not exist" in line]
    assert len(problem) == 1
    assert str(missing) in problem[0]


def test_unknown_binary_file_lists_supported_formats(tmp_path: Path) -> None:
    blob = tmp_path / "blob.bin"
    blob.write_bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    (r,) = ingest([blob], tmp_path / "ds").recordings
    assert r.status == "failed"
    assert str(blob) in r.reason
    assert "no supported recording format" in r.reason
    for name in ("MCAP", "ROS 1", "ROS 2", "TUM"):
        assert name in r.reason


def test_folder_of_junk_lists_supported_formats(tmp_path: Path) -> None:
    junk = tmp_path / "junk"
    (junk / "deeper").mkdir(parents=True)
    (junk / "notes.txt").write_text("these are notes, not a trajectory\nsecond line\n")
    (junk / "deeper" / "blob.dat").write_bytes(b"\x00\x01garbage" * 100)
    report = ingest([junk], tmp_path / "ds")
    assert not report.ok
    (r,) = report.recordings
    assert r.status == "failed"
    assert "holds no supported recording" in r.reason
    assert "MCAP" in r.reason and "ROS 1" in r.reason


# --------------------------------------------------------------------------- truncated, corrupt
@pytest.mark.parametrize("fmt", ["mcap", "ros1-bag"])
def test_truncated_recording_is_salvaged(
    fmt: str, tiny_recordings: dict[str, Path], tmp_path: Path
) -> None:
    full = one(tiny_recordings[fmt], tmp_path / "full")
    assert full.status == "done"
    short = cut(tiny_recordings[fmt], tmp_path / f"cut{tiny_recordings[fmt].suffix}", 0.6)
    r = one(short, tmp_path / "ds")
    assert r.status == "done", r.reason
    assert 0 < r.frames < full.frames
    assert any("truncated" in w for w in said(r.warnings, tmp_path)), r.warnings
    f = frames_of(tmp_path / "ds")
    assert f["t_ns"].size == r.frames
    assert np.all(np.diff(f["t_ns"]) > 0)
    marker = Dataset.open(tmp_path / "ds").marker(r.recording_id)
    assert marker is not None and marker["status"] == "done"
    assert any("truncated" in w for w in said(marker["warnings"], tmp_path))


@pytest.mark.parametrize("fmt", ["mcap", "ros1-bag"])
def test_truncated_recording_warns_once(
    fmt: str, tiny_recordings: dict[str, Path], tmp_path: Path
) -> None:
    short = cut(tiny_recordings[fmt], tmp_path / f"cut{tiny_recordings[fmt].suffix}", 0.6)
    r = one(short, tmp_path / "ds")
    assert r.status == "done", r.reason
    cut_warnings = [w for w in said(r.warnings, tmp_path) if "truncated" in w]
    assert len(cut_warnings) == 1, cut_warnings


@pytest.mark.parametrize("fmt", ["mcap", "ros1-bag"])
@pytest.mark.parametrize("where", [0.3, 0.5, 0.8])
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_corrupt_recording_is_never_an_internal_error(
    fmt: str, where: float, tiny_recordings: dict[str, Path], tmp_path: Path
) -> None:
    bad = spoil(tiny_recordings[fmt], tmp_path / f"bad{tiny_recordings[fmt].suffix}", where)
    r = one(bad, tmp_path / "ds")
    assert "internal error" not in r.reason
    if r.status == "done":
        assert r.frames > 0
        f = frames_of(tmp_path / "ds")
        assert np.all(np.isfinite(f["position_m"]))
        warned = any("corrupt" in w or "decoded" in w for w in said(r.warnings, tmp_path))
        if not warned:
            # the damage lay in image pixels that no keyframe needed (never decompressed):
            # then nothing of the dataset may differ from the intact recording's
            clean = one(tiny_recordings[fmt], tmp_path / "clean")
            assert clean.status == "done"
            g = frames_of(tmp_path / "clean")
            np.testing.assert_array_equal(f["t_ns"], g["t_ns"])
            np.testing.assert_array_equal(f["position_m"], g["position_m"])
            np.testing.assert_array_equal(f["is_keyframe"], g["is_keyframe"])
    else:
        assert r.status == "failed"
        assert str(bad) in r.reason


@pytest.mark.parametrize("fmt", ["mcap", "ros1-bag"])
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_corrupt_recording_failure_names_the_corruption(
    fmt: str, tiny_recordings: dict[str, Path], tmp_path: Path
) -> None:
    """Garbage in the middle: done with a warning, or failed with a reason that says the file is
    corrupt (not a misleading advice about the config); or, where the garbage fell in pixels
    of images no keyframe uses (MCAP: never decompressed; ROS 1: bags carry no checksum),
    done with the same frames as the intact file."""
    bad = spoil(tiny_recordings[fmt], tmp_path / f"bad{tiny_recordings[fmt].suffix}", 0.5)
    r = one(bad, tmp_path / "ds")
    assert "internal error" not in r.reason
    told = said([r.reason, *r.warnings], tmp_path)
    if not any("corrupt" in s or "truncated" in s for s in told):
        assert r.status == "done", told
        clean = one(tiny_recordings[fmt], tmp_path / "clean")
        f, g = frames_of(tmp_path / "ds"), frames_of(tmp_path / "clean")
        assert clean.frames == r.frames
        np.testing.assert_array_equal(f["position_m"], g["position_m"])


# --------------------------------------------------------------------------- batches
def test_batch_with_one_bad_recording(tiny_mcap: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"this is not an mcap at all" * 50)
    report = ingest([bad, tiny_mcap], tmp_path / "ds")
    by_source = {Path(r.source).name: r for r in report.recordings}
    assert set(by_source) == {"bad.mcap", tiny_mcap.name}
    assert by_source[tiny_mcap.name].status == "done"
    assert by_source[tiny_mcap.name].frames > 0
    assert by_source["bad.mcap"].status == "failed"
    assert "bad.mcap" in by_source["bad.mcap"].reason
    assert not report.ok
    assert report.totals()["done"] == 1 and report.totals()["failed"] == 1
    assert Dataset.open(tmp_path / "ds").recording_ids() == [by_source[tiny_mcap.name].recording_id]


def test_batch_with_one_bad_recording_cli_exits_1(tiny_mcap: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\xff" * 64)
    out = tmp_path / "ds"
    result = CliRunner().invoke(main, [str(bad), str(tiny_mcap), "-o", str(out)])
    assert result.exit_code == 1
    assert "Traceback" not in result.output
    assert "1 done" in result.output and "1 failed" in result.output
    assert Dataset.open(out).recording_ids() == [tiny_mcap.stem]


# --------------------------------------------------------------------------- roles
def test_recording_without_pose(tmp_path: Path) -> None:
    path = write_rig(tmp_path / "nopose.mcap", poses=[])
    r = one(path, tmp_path / "ds")
    assert r.status == "failed"
    assert "no pose topic" in r.reason
    for topic in (COLOR_TOPIC, DEPTH_TOPIC, COLOR_INFO_TOPIC, "/tf_static"):
        assert topic in r.reason
    assert "--topic pose=" in r.reason


def test_recording_without_depth(tmp_path: Path) -> None:
    path = write_rig(tmp_path / "odom_only.mcap", color=None, depth=None)
    r = one(path, tmp_path / "ds")
    assert r.status == "failed"
    assert "no depth image topic" in r.reason
    assert ODOM_TOPIC in r.reason
    assert "--topic depth=" in r.reason
    assert "--pose-only" in r.reason


def test_recording_without_depth_pose_only(tmp_path: Path) -> None:
    path = write_rig(tmp_path / "odom_only.mcap", color=None, depth=None)
    r = one(path, tmp_path / "ds", IngestConfig(pose_only=True))
    assert r.status == "done", r.reason
    assert r.keyframes == 0
    assert r.frames == 61
    f = frames_of(tmp_path / "ds")
    assert not f["is_keyframe"].any()
    assert np.all(f["keyframe_index"] == -1)


@pytest.mark.parametrize(
    ("role", "encoding", "supported"),
    [
        ("depth", "yuv422", ("16UC1", "32FC1")),
        ("color", "bayer_rggb8", ("rgb8", "bgr8", "mono8")),
    ],
)
def test_unsupported_image_encoding(
    role: str, encoding: str, supported: tuple[str, ...], tmp_path: Path
) -> None:
    kwargs = {"color": encoding} if role == "color" else {"depth": encoding}
    path = write_rig(tmp_path / f"{encoding}.mcap", **kwargs)
    r = one(path, tmp_path / "ds")
    assert r.status == "failed"
    assert "internal error" not in r.reason
    assert repr(encoding) in r.reason
    topic = COLOR_TOPIC if role == "color" else DEPTH_TOPIC
    assert topic in r.reason
    for enc in supported:
        assert enc in r.reason
    assert Dataset.open(tmp_path / "ds").recording_ids() == []


def test_ambiguous_pose_topics(tmp_path: Path) -> None:
    path = write_rig(
        tmp_path / "two_poses.mcap",
        pose_topics=("/vicon/pose", "/slam/pose"),
        pose_type="pose_stamped",
        color=None,
        depth=None,
    )
    r = one(path, tmp_path / "ds", IngestConfig(pose_only=True))
    assert r.status == "failed"
    assert "/vicon/pose" in r.reason and "/slam/pose" in r.reason
    assert "2 geometry_msgs/msg/PoseStamped topics" in r.reason
    assert "--topic pose=" in r.reason

    fixed = one(path, tmp_path / "ds", IngestConfig(pose_only=True, topics={"pose": "/slam/pose"}))
    assert fixed.status == "done", fixed.reason
    assert fixed.frames == 61
    marker = Dataset.open(tmp_path / "ds").marker(fixed.recording_id)
    assert marker is not None and marker["roles"]["pose"] == "/slam/pose"


def test_ambiguous_pose_topics_cli(tmp_path: Path) -> None:
    path = write_rig(
        tmp_path / "two_poses.mcap",
        pose_topics=("/vicon/pose", "/slam/pose"),
        pose_type="pose_stamped",
        color=None,
        depth=None,
    )
    out = str(tmp_path / "ds")
    runner = CliRunner()
    failed = runner.invoke(main, [str(path), "-o", out, "--pose-only"])
    assert failed.exit_code == 1
    assert "/vicon/pose" in failed.output and "/slam/pose" in failed.output
    ok = runner.invoke(main, [str(path), "-o", out, "--pose-only", "--topic", "pose=/vicon/pose"])
    assert ok.exit_code == 0, ok.output
    assert "1 done" in ok.output


# --------------------------------------------------------------------------- bad poses
def test_nan_and_inf_poses_are_dropped_and_counted(
    clean_rig: tuple[Path, dict[str, np.ndarray]], tmp_path: Path
) -> None:
    _, ref = clean_rig
    good = walk()
    nan, inf = math.nan, math.inf
    spoilt: list[tuple[tuple[float, float, float], tuple[float, float, float, float]]] = [
        ((nan, 0.0, 1.2), (0.0, 0.0, 0.0, 1.0)),
        ((0.5, nan, 1.2), (0.0, 0.0, 0.0, 1.0)),
        ((0.5, 0.0, inf), (0.0, 0.0, 0.0, 1.0)),
        ((0.5, 0.0, 1.2), (0.0, 0.0, 0.0, 0.0)),
        ((0.5, 0.0, 1.2), (nan, 0.0, 0.0, 1.0)),
        ((0.5, 0.0, 1.2), (0.0, 0.0, 0.0, -inf)),
        ((-inf, inf, nan), (0.0, 0.0, 0.0, 0.0)),
    ]
    poses: list[Pose] = []
    at = {20 + 37 * k: s for k, s in enumerate(spoilt)}
    for i, sample in enumerate(good):
        poses.append(sample)
        if i in at:
            p, q = at[i]
            poses.append((sample[0] + 5_000_000, p, q))  # between two good samples
    path = write_rig(tmp_path / "nan.mcap", poses)
    r = one(path, tmp_path / "ds")
    assert r.status == "done", r.reason
    assert r.dropped.invalid_pose == len(spoilt)
    assert r.dropped.out_of_order == 0 and r.dropped.duplicate == 0
    f = frames_of(tmp_path / "ds")
    for col in ("position_m", "orientation_xyzw", "velocity_mps", "angular_velocity_radps"):
        assert np.all(np.isfinite(f[col])), col
    assert_same_frames(f, ref)


def test_time_running_backwards_is_dropped_and_counted(
    clean_rig: tuple[Path, dict[str, np.ndarray]], tmp_path: Path
) -> None:
    _, ref = clean_rig
    cfg = IngestConfig()
    jump_ns = 2_000_000_000
    assert jump_ns > cfg.reorder_window_s * 1e9
    good = walk()
    back_at = {230, 231, 232, 260, 290}
    poses: list[Pose] = []
    for i, sample in enumerate(good):
        poses.append(sample)
        if i in back_at:
            # a stamp 2 s in the past, and a position that would show if it were kept
            poses.append((sample[0] - jump_ns + 3_000_000, (100.0, 100.0, 100.0), sample[2]))
    path = write_rig(tmp_path / "backwards.mcap", poses)
    r = one(path, tmp_path / "ds", cfg)
    assert r.status == "done", r.reason
    assert r.dropped.out_of_order == len(back_at)
    assert r.dropped.invalid_pose == 0 and r.dropped.duplicate == 0
    f = frames_of(tmp_path / "ds")
    assert np.all(np.diff(f["t_ns"]) > 0)
    assert np.all(np.abs(f["position_m"]) < 50)
    assert_same_frames(f, ref)


def test_small_jitter_is_reordered_without_drops(
    clean_rig: tuple[Path, dict[str, np.ndarray]], tmp_path: Path
) -> None:
    _, ref = clean_rig
    poses = walk()
    swaps = [(10, 14), (50, 52), (101, 105), (150, 151), (222, 226), (280, 284)]
    for a, b in swaps:
        assert poses[b][0] - poses[a][0] <= 50_000_000
        poses[a], poses[b] = poses[b], poses[a]
    path = write_rig(tmp_path / "jitter.mcap", poses)
    r = one(path, tmp_path / "ds")
    assert r.status == "done", r.reason
    assert r.dropped.as_dict() == {
        "duplicate": 0,
        "out_of_order": 0,
        "invalid_pose": 0,
        "undecodable": 0,
        "short_stretch": 0,
        "short_stretch_s": 0.0,
        "keyframe_without_images": 0,
    }
    f = frames_of(tmp_path / "ds")
    assert np.all(np.diff(f["t_ns"]) > 0)
    assert_same_frames(f, ref)


def test_duplicate_messages_are_counted(
    clean_rig: tuple[Path, dict[str, np.ndarray]], tmp_path: Path
) -> None:
    _, ref = clean_rig
    twice = {0, 7, 99, 100, 250, 300}
    poses: list[Pose] = []
    for i, sample in enumerate(walk()):
        poses.append(sample)
        if i in twice:
            poses.append(sample)
    path = write_rig(tmp_path / "dupes.mcap", poses)
    r = one(path, tmp_path / "ds")
    assert r.status == "done", r.reason
    assert r.dropped.duplicate == len(twice)
    assert r.dropped.out_of_order == 0 and r.dropped.invalid_pose == 0
    assert_same_frames(frames_of(tmp_path / "ds"), ref)


# --------------------------------------------------------------------------- output folders
def test_output_of_another_format_version(tiny_mcap: Path, tmp_path: Path) -> None:
    out = tmp_path / "ds"
    (out / "meta").mkdir(parents=True)
    (out / "meta" / "info.json").write_text(json.dumps({"format_version": 99, "fps": 20.0}))
    before = snapshot(out)
    with pytest.raises(DatasetError) as err:
        ingest([tiny_mcap], out)
    text = str(err.value)
    assert "format_version 99" in text
    assert "version 1" in text
    assert str(out) in text
    assert snapshot(out) == before

    result = CliRunner().invoke(main, [str(tiny_mcap), "-o", str(out)])
    assert result.exit_code == 2
    assert "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "99" in lines[0]
    assert snapshot(out) == before


@pytest.mark.parametrize("layout", ["notes.txt", "meta/notes.txt"])
def test_output_not_empty_and_not_a_dataset(tiny_mcap: Path, tmp_path: Path, layout: str) -> None:
    out = tmp_path / "mine"
    (out / layout).parent.mkdir(parents=True, exist_ok=True)
    (out / layout).write_text("my own files\n")
    before = snapshot(out)
    with pytest.raises(DatasetError) as err:
        ingest([tiny_mcap], out)
    assert "not empty" in str(err.value) and "not an EgoNav dataset" in str(err.value)
    assert snapshot(out) == before

    result = CliRunner().invoke(main, [str(tiny_mcap), "-o", str(out)])
    assert result.exit_code == 2
    assert len(result.stderr.strip().splitlines()) == 1
    assert snapshot(out) == before


def test_output_is_a_file(tiny_mcap: Path, tmp_path: Path) -> None:
    out = tmp_path / "ds.parquet"
    out.write_bytes(b"not a folder")
    with pytest.raises(DatasetError, match="is a file"):
        ingest([tiny_mcap], out)
    assert out.read_bytes() == b"not a folder"


def test_single_recording_api_never_raises(tmp_path: Path) -> None:
    r = ingest_recording(tmp_path / "missing.bag", tmp_path / "ds")
    assert r.status == "failed" and "does not exist" in r.reason
    bad_out = tmp_path / "file"
    bad_out.write_text("x")
    r = ingest_recording(tmp_path / "missing.bag", bad_out)
    assert r.status == "failed" and "is a file" in r.reason


@pytest.mark.parametrize("verify", [False, True])
def test_flipped_bits_are_salvaged_or_reported_never_a_crash(
    verify: bool, tiny_recordings: dict[str, Path], tmp_path: Path
) -> None:
    """Single bit flips across an MCAP: the recording is done (damaged chunks left out with a
    warning, or the damage fell where nothing is used) or fails with a reason; with
    verify_checksums every flip inside a chunk's data is noticed."""
    src = tiny_recordings["mcap"]
    data = src.read_bytes()
    clean = one(src, tmp_path / "clean")
    rng = np.random.default_rng(7)
    noticed = 0
    for k, at in enumerate(rng.integers(200, len(data) - 2000, 12)):
        flipped = bytearray(data)
        flipped[at] ^= 1 << int(rng.integers(0, 8))
        path = tmp_path / f"flip{k}.mcap"
        path.write_bytes(bytes(flipped))
        r = one(path, tmp_path / f"ds{k}", IngestConfig(verify_checksums=verify))
        assert "internal error" not in r.reason, r.reason
        told = [w for w in r.warnings if "corrupt" in w or "truncated" in w] + (
            [r.reason] if r.status == "failed" else []
        )
        noticed += bool(told)
        if r.status == "done" and not told:
            assert r.frames == clean.frames
    if verify:
        assert noticed >= 10  # nearly all of the file is chunk data
