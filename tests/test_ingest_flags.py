"""The ingest settings as command-line flags (--max-gap, --image-tolerance, --pose-frame,
--set KEY=VALUE) over a --config file, and --topic over a batch of real recordings."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner, Result
from egonav_cli.ingest import main as ingest_main
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from egonav_data.config import IngestConfig
from egonav_data.recording import discover_sources, open_recording
from egonav_data.recording.roles import resolve_roles
from egonav_data.store.layout import load_frames, load_keyframes
from egonav_data.synth import SynthConfig, write_synthetic_recording
from tests.conftest import real

T0 = 1_700_000_000_000_000_000
GAP_S = 0.4
"""The pause in the test walk's poses: over the default max_gap_s (0.25), under 0.5."""
STORE = get_typestore(Stores.ROS1_NOETIC)
STORE.register(
    get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage")
)


def _stamp(t_ns: int) -> object:
    Time = STORE.types["builtin_interfaces/msg/Time"]
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def _pose_walk(path: Path) -> Path:
    """A ROS 1 bag (rosbags' writer, LZ4 chunks of 16 KiB) with one PoseStamped topic at
    50 Hz: 2 s of walking, a GAP_S pause, 2 s more."""
    msgs = STORE.types
    times = [T0 + round(k * 0.02e9) for k in range(100)]
    times += [times[-1] + round(GAP_S * 1e9) + round(k * 0.02e9) for k in range(100)]
    w = Bag1Writer(path)
    w.set_compression(Bag1Writer.CompressionFormat.LZ4)
    w.chunk_threshold = 16 * 1024
    with w:
        conn = w.add_connection("/walker/pose", "geometry_msgs/msg/PoseStamped", typestore=STORE)
        for k, t in enumerate(times):
            x = 1.2 * (t - T0) / 1e9
            msg = msgs["geometry_msgs/msg/PoseStamped"](
                header=msgs["std_msgs/msg/Header"](seq=k, stamp=_stamp(t), frame_id="map"),
                pose=msgs["geometry_msgs/msg/Pose"](
                    position=msgs["geometry_msgs/msg/Point"](x=x, y=0.0, z=1.6),
                    orientation=msgs["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                ),
            )
            w.write(conn, t, STORE.serialize_ros1(msg, "geometry_msgs/msg/PoseStamped"))
    return path


def _tf_two_leaves(path: Path) -> Path:
    """A ROS 1 bag with /tf only: map -> walker (walks along x) and map -> cart (along y),
    two leaves of the tree, so the body frame must be named."""
    msgs = STORE.types
    with Bag1Writer(path) as w:
        conn = w.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=STORE)
        for k in range(150):
            t = T0 + round(k * 0.02e9)
            s = 1.0 * k * 0.02
            tfs = [
                msgs["geometry_msgs/msg/TransformStamped"](
                    header=msgs["std_msgs/msg/Header"](seq=k, stamp=_stamp(t), frame_id="map"),
                    child_frame_id=child,
                    transform=msgs["geometry_msgs/msg/Transform"](
                        translation=msgs["geometry_msgs/msg/Vector3"](x=x, y=y, z=1.6),
                        rotation=msgs["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                    ),
                )
                for child, x, y in (("walker", s, 0.0), ("cart", 0.0, s))
            ]
            msg = msgs["tf2_msgs/msg/TFMessage"](transforms=tfs)
            w.write(conn, t, STORE.serialize_ros1(msg, "tf2_msgs/msg/TFMessage"))
    return path


@pytest.fixture(scope="module")
def walk_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _pose_walk(tmp_path_factory.mktemp("gap") / "gap_walk.bag")


@pytest.fixture(scope="module")
def rgbd(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rgbd") / "walk.mcap"
    cfg = SynthConfig(duration_s=3.0, width=48, height=36, rgbd_hz=10.0, pose_hz=100.0)
    write_synthetic_recording(path, cfg)
    return path


def _run(*args: object) -> Result:
    return CliRunner().invoke(ingest_main, [str(a) for a in args])


def _marker(out: Path) -> dict:
    (marker,) = (out / "meta" / "recordings").glob("*.json")
    return json.loads(marker.read_text())


def _error_line(r: Result) -> str:
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1, r.output
    return lines[0]


def test_max_gap_joins_the_segments_the_default_splits(walk_bag: Path, tmp_path: Path) -> None:
    r = _run(walk_bag, "-o", tmp_path / "a", "--pose-only", "-q")
    assert r.exit_code == 0, r.output
    split = _marker(tmp_path / "a")
    assert split["counts"]["segments"] == 2 and split["counts"]["gaps"] == 1
    r = _run(walk_bag, "-o", tmp_path / "b", "--pose-only", "--max-gap", "0.5", "-q")
    assert r.exit_code == 0, r.output
    joined = _marker(tmp_path / "b")
    assert joined["counts"]["segments"] == 1 and joined["counts"]["gaps"] == 0
    assert joined["config"]["max_gap_s"] == 0.5
    # frames across the pause are interpolated: more of them than with the split
    assert joined["counts"]["frames"] > split["counts"]["frames"]


def test_flag_and_set_beat_the_config_file(walk_bag: Path, tmp_path: Path) -> None:
    toml = tmp_path / "ingest.toml"
    toml.write_text("[ingest]\nmax_gap_s = 0.5\npose_only = true\n")
    r = _run(walk_bag, "-o", tmp_path / "file", "--config", toml, "-q")
    assert r.exit_code == 0, r.output
    assert _marker(tmp_path / "file")["counts"]["segments"] == 1
    for i, flag in enumerate((["--max-gap", "0.25"], ["--set", "max_gap_s=0.25"])):
        out = tmp_path / f"flag{i}"
        r = _run(walk_bag, "-o", out, "--config", toml, *flag, "-q")
        assert r.exit_code == 0, r.output
        m = _marker(out)
        assert m["counts"]["segments"] == 2, flag
        assert m["config"]["max_gap_s"] == 0.25 and m["config"]["pose_only"] is True


def test_pose_frame_picks_the_body_among_tf_leaves(tmp_path: Path) -> None:
    bag = _tf_two_leaves(tmp_path / "two_leaves.bag")
    r = _run(bag, "-o", tmp_path / "none", "--pose-only", "-q")
    assert r.exit_code == 1 and "pose_frame" in r.output
    for frame, axis in (("walker", 0), ("cart", 1)):
        out = tmp_path / frame
        r = _run(bag, "-o", out, "--pose-only", "--pose-frame", frame, "-q")
        assert r.exit_code == 0, r.output
        pos = load_frames(out)["position_m"]
        moved = pos[-1] - pos[0]
        assert abs(moved[axis]) > 2.0 and abs(moved[1 - axis]) < 1e-6, (frame, moved)


def test_image_tolerance_bounds_the_keyframes_image_gap(rgbd: Path, tmp_path: Path) -> None:
    gaps, picked = {}, {}
    for tol in ("0.05", "0.001"):
        out = tmp_path / tol
        r = _run(rgbd, "-o", out, "--image-tolerance", tol, "-q")
        assert r.exit_code == 0, r.output
        f, k = load_frames(out), load_keyframes(out)
        assert _marker(out)["config"]["image_tolerance_s"] == float(tol)
        gaps[tol] = np.abs(k["image_t_ns"] - f["t_ns"][k["frame_index"]]) / 1e9
        picked[tol] = k["frame_index"].tolist()
    assert gaps["0.05"].max() > 0.001  # the default takes images farther off than 1 ms
    assert gaps["0.001"].size > 0 and picked["0.001"] != picked["0.05"]
    assert np.all(gaps["0.001"] <= 0.001 + 1e-9)


def test_set_gives_a_tuple_and_a_bool(rgbd: Path, tmp_path: Path) -> None:
    ext = "0.1,0.2,1.5,0,0,0,1"
    r = _run(rgbd, "-o", tmp_path / "a", "--set", f"camera_extrinsic={ext}", "-q")
    assert r.exit_code == 0, r.output
    m = _marker(tmp_path / "a")
    assert m["config"]["camera_extrinsic"] == [0.1, 0.2, 1.5, 0.0, 0.0, 0.0, 1.0]
    t_bc = np.array(m["camera"]["T_body_camera"]).reshape(4, 4)
    assert t_bc[:3, 3] == pytest.approx([0.1, 0.2, 1.5]) and np.allclose(t_bc[:3, :3], np.eye(3))
    assert m["counts"]["keyframes"] > 0
    r = _run(rgbd, "-o", tmp_path / "b", "--set", "pose_only=yes", "-q")
    assert r.exit_code == 0, r.output
    m = _marker(tmp_path / "b")
    assert m["config"]["pose_only"] is True and m["counts"]["keyframes"] == 0
    assert m["counts"]["frames"] > 0


@pytest.mark.parametrize(
    ("pair", "names"),
    [
        ("bogus=1", ["'bogus'", "valid keys", "max_gap_s", "image_tolerance_s"]),
        ("pose_only=maybe", ["pose_only", "'maybe'", "true or false"]),
        ("canny_low=2.5", ["canny_low", "'2.5'", "an integer"]),
        ("max_gap_s=soon", ["max_gap_s", "'soon'", "a number"]),
        ("intrinsics=500,500,x,240", ["intrinsics", "'500,500,x,240'", "comma-separated"]),
        ("max_gap_s", ["'max_gap_s'", "KEY=VALUE"]),
        ("topics=pose", ["topics", "--topic"]),
    ],
)
def test_bad_set_exits_2_with_one_line(
    walk_bag: Path, tmp_path: Path, pair: str, names: list[str]
) -> None:
    out = tmp_path / "d"
    r = _run(walk_bag, "-o", out, "--set", pair)
    assert r.exit_code == 2
    line = _error_line(r)
    assert line.startswith("egonav-ingest: error: --set") or "error:" in line
    for name in names:
        assert name in line, (name, line)
    assert not out.exists()  # nothing written


def test_set_value_the_config_refuses_exits_2(walk_bag: Path, tmp_path: Path) -> None:
    r = _run(walk_bag, "-o", tmp_path / "d", "--pose-only", "--set", "fps=-3")
    assert r.exit_code == 2
    assert "fps" in _error_line(r) and "-3" in _error_line(r)


EVO = ("evo_pose_bags",)


def test_topic_override_falls_back_per_recording_of_a_batch() -> None:
    """resolve_roles over the real evo folder: `pose=groundtruth` fits ROS_example.bag only;
    the others fall back to the pose found by type (not strict) or fail (strict)."""
    folder = real(*EVO)
    paths, bad = discover_sources([folder])
    assert not bad and len(paths) == 5
    cfg = IngestConfig(topics={"pose": "groundtruth"}, pose_only=True)
    chosen, notes, refused = {}, {}, 0
    for p in paths:
        with open_recording(p) as rec:
            roles = resolve_roles(rec.topics(), cfg, rec.extras(), str(p), strict=False)
            chosen[p.name], notes[p.name] = roles.pose_tracks, roles.notes
            try:
                resolve_roles(rec.topics(), cfg, rec.extras(), str(p))
            except Exception as exc:
                refused += 1
                assert "has no topic 'groundtruth'" in str(exc) and "Topics found" in str(exc)
    assert refused == 4
    assert chosen["ROS_example.bag"] == ("groundtruth",) and notes["ROS_example.bag"] == ()
    assert chosen["nav2_turtlebot.mcap"] == ("/odom",)
    assert chosen["tf_example.bag"] == ("/tf",) and chosen["tf_example"] == ("/tf",)
    assert chosen["freiburg1_xyz-groundtruth.txt"] == ("/pose",)
    (note,) = notes["nav2_turtlebot.mcap"]
    assert str(folder / "nav2_turtlebot.mcap") in note
    assert "'groundtruth'" in note and "'/odom'" in note


def test_topic_override_on_a_batch_warns_and_goes_on(tmp_path: Path) -> None:
    folder = real(*EVO)
    report = tmp_path / "report.json"
    r = _run(
        folder,
        "-o",
        tmp_path / "d",
        "--topic",
        "pose=groundtruth",
        "--pose-only",
        "-q",
        "--report",
        report,
    )
    assert r.exit_code == 0, r.output
    assert "recordings: 5 done" in r.output
    recs = {Path(x["source"]).name: x for x in json.loads(report.read_text())["recordings"]}
    assert all(x["status"] == "done" for x in recs.values())
    warned = [w for w in recs["nav2_turtlebot.mcap"]["warnings"] if "'groundtruth'" in w]
    assert len(warned) == 1 and "nav2_turtlebot.mcap" in warned[0] and "'/odom'" in warned[0]
    assert not any("'groundtruth'" in w for w in recs["ROS_example.bag"]["warnings"])


def test_topic_override_on_one_recording_still_fails(tmp_path: Path) -> None:
    src = real(*EVO, "nav2_turtlebot.mcap")
    r = _run(src, "-o", tmp_path / "d", "--topic", "pose=groundtruth", "--pose-only", "-q")
    assert r.exit_code == 1
    assert "--topic pose=groundtruth" in r.output and "has no topic 'groundtruth'" in r.output
    assert "/odom [nav_msgs/msg/Odometry]" in r.output
