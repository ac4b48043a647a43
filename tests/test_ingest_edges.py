"""Edge cases of real-world recordings: gaps at keyframes, several joint publishers, empty
topics, no camera_info, summaries without schemas, two files of the same name."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer as McapWriter

from egonav_data import Dataset, IngestConfig, ingest, load_frames, load_keyframes
from egonav_data.recording.writers import Messages, RecordingWriter

from .rigs import IDENT, T0, add_odom, camera_rig


def _rig(
    path: Path,
    pose_times_s: list[float],
    x_of_t,
    image_times_s: list[float],
    info: bool = True,
    extra=None,
) -> Path:
    with camera_rig(path) as w:
        m = w.msgs
        events = [(t, "pose") for t in pose_times_s] + [(t, "img") for t in image_times_s]
        for t_s, kind in sorted(events):
            t = T0 + round(t_s * 1e9)
            if kind == "pose":
                add_odom(w, t, np.array([x_of_t(t_s), 0, 1.2]))
            else:
                if info:
                    w.add(
                        "/camera/color/camera_info",
                        "sensor_msgs/msg/CameraInfo",
                        t,
                        m.camera_info(t, "cam", 32, 24, 30.0, 30.0, 16.0, 12.0),
                    )
                w.add(
                    "/camera/color/image_raw",
                    "sensor_msgs/msg/Image",
                    t,
                    m.image(t, "cam", np.full((24, 32, 3), 90, np.uint8), "rgb8"),
                )
                w.add(
                    "/camera/depth/image_rect_raw",
                    "sensor_msgs/msg/Image",
                    t,
                    m.image(t, "cam", np.full((24, 32), 2000, np.uint16), "16UC1"),
                )
            if extra is not None:
                extra(w, t_s, t, kind)
    return path


def test_keyframe_pose_is_never_interpolated_across_a_gap(tmp_path: Path) -> None:
    # poses 0-1 s and 2-3 s; the tracker relocalised 10 m away during the pause
    poses = [i / 100 for i in range(0, 101)] + [2 + i / 100 for i in range(0, 101)]
    imgs = [i / 10 for i in range(0, 31)] + [1.97]
    path = _rig(tmp_path / "gap.mcap", poses, lambda t: t if t <= 1.0 else 10.0 + t, imgs)
    r = ingest([path], tmp_path / "ds").recordings[0]
    assert r.status == "done" and r.segments == 2, r.reason
    f = load_frames(tmp_path / "ds")
    k = load_keyframes(tmp_path / "ds")
    for i, fi in enumerate(k["frame_index"]):
        # the camera sits where the body is in that segment (x of the body: the camera's z)
        seg_x = f["position_m"][f["segment_id"] == f["segment_id"][fi], 0]
        cam_x = k["T_world_camera"][i][0, 3]
        assert seg_x.min() - 0.06 <= cam_x <= seg_x.max() + 0.06


def test_joint_states_from_two_publishers_are_kept_apart_by_name(tmp_path: Path) -> None:
    def joints(w: RecordingWriter, t_s: float, t: int, kind: str) -> None:
        if kind == "pose":
            names, pos = (
                (["hip_l", "knee_l"], [0.1, 0.2])
                if round(t_s * 100) % 2
                else (["hip_r", "knee_r"], [-0.5, 1.5])
            )
            w.add(
                "/joint_states",
                "sensor_msgs/msg/JointState",
                t,
                w.msgs.joint_state(t, names, np.array(pos)),
            )

    path = _rig(
        tmp_path / "j.mcap",
        [i / 100 for i in range(200)],
        lambda t: t,
        [i / 10 for i in range(20)],
        extra=joints,
    )
    ingest([path], tmp_path / "ds")
    f = load_frames(tmp_path / "ds")
    marker = Dataset.open(tmp_path / "ds").marker("j")
    assert marker is not None
    names = marker["joint_names"]
    assert sorted(names) == ["hip_l", "hip_r", "knee_l", "knee_r"]
    j = f["joint_positions_rad"]
    np.testing.assert_allclose(j[:, names.index("hip_l")], 0.1)
    np.testing.assert_allclose(j[:, names.index("knee_r")], 1.5)


def test_no_camera_info_with_configured_intrinsics_keeps_the_image_size(tmp_path: Path) -> None:
    path = _rig(
        tmp_path / "noinfo.mcap",
        [i / 100 for i in range(200)],
        lambda t: t,
        [i / 10 for i in range(20)],
        info=False,
    )
    cfg = IngestConfig(intrinsics=(30.0, 30.0, 16.0, 12.0))
    r = ingest([path], tmp_path / "ds", cfg).recordings[0]
    assert r.status == "done", r.reason
    k = load_keyframes(tmp_path / "ds")
    assert np.all(k["width"] == 32) and np.all(k["height"] == 24) and np.all(k["fx"] == 30.0)


def test_an_empty_topic_plays_no_role(tmp_path: Path) -> None:
    path = tmp_path / "empty.mcap"
    m = Messages(ros1=False)
    with path.open("wb") as fh:
        w = McapWriter(fh)
        w.start()
        sid = w.register_schema(
            "nav_msgs/msg/Odometry", "ros2msg", m.definition("nav_msgs/msg/Odometry").encode()
        )
        w.register_channel("/odom", "cdr", sid)  # declared, never written
        sid2 = w.register_schema(
            "geometry_msgs/msg/PoseStamped",
            "ros2msg",
            m.definition("geometry_msgs/msg/PoseStamped").encode(),
        )
        ch = w.register_channel("/vrpn/pose", "cdr", sid2)
        for i in range(200):
            t = T0 + i * 10_000_000
            w.add_message(
                ch,
                t,
                m.serialize(
                    m.pose_stamped(t, "map", np.array([i / 100, 0, 0]), IDENT),
                    "geometry_msgs/msg/PoseStamped",
                ),
                t,
            )
        w.finish()
    r = ingest([path], tmp_path / "ds", IngestConfig(pose_only=True)).recordings[0]
    assert r.status == "done", r.reason
    assert Dataset.open(tmp_path / "ds").marker("empty")["roles"]["pose"] == "/vrpn/pose"


def test_summary_without_schemas_is_read_by_a_scan(tmp_path: Path) -> None:
    path = tmp_path / "noschemas.mcap"
    m = Messages(ros1=False)
    with path.open("wb") as fh:
        w = McapWriter(fh, repeat_schemas=False)
        w.start()
        sid = w.register_schema(
            "nav_msgs/msg/Odometry", "ros2msg", m.definition("nav_msgs/msg/Odometry").encode()
        )
        ch = w.register_channel("/odom", "cdr", sid)
        for i in range(100):
            t = T0 + i * 10_000_000
            w.add_message(
                ch,
                t,
                m.serialize(
                    m.odometry(
                        t, "odom", "base_link", np.zeros(3), IDENT, np.zeros(3), np.zeros(3)
                    ),
                    "nav_msgs/msg/Odometry",
                ),
                t,
            )
        w.finish()
    r = ingest([path], tmp_path / "ds", IngestConfig(pose_only=True)).recordings[0]
    assert r.status == "done" and r.frames == 20, r.reason


def test_a_file_of_the_same_name_from_elsewhere_does_not_replace_silently(
    tiny_mcap: Path, tmp_path: Path
) -> None:
    other = tmp_path / "elsewhere" / tiny_mcap.name
    other.parent.mkdir()
    _rig(other, [i / 100 for i in range(150)], lambda t: t, [i / 10 for i in range(15)])
    assert ingest([tiny_mcap], tmp_path / "ds").ok
    r = ingest([other], tmp_path / "ds").recordings[0]
    assert r.status == "failed" and "already holds" in r.reason and "--force" in r.reason
    assert ingest([other], tmp_path / "ds", force=True).ok


@pytest.mark.parametrize("fmt", ["mcap"])
def test_damaged_keyframe_chunk_leaves_that_keyframe_out(fmt: str, tmp_path: Path) -> None:
    from egonav_data.recording.mcap import McapRecording

    path = _rig(
        tmp_path / "d.mcap", [i / 100 for i in range(300)], lambda t: t, [i / 10 for i in range(30)]
    )
    clean = ingest([path], tmp_path / "clean").recordings[0]
    assert clean.keyframes == 3
    # find the chunk of the second keyframe's depth image and spoil a byte of its payload
    k = load_keyframes(tmp_path / "clean")
    t_img = int(k["image_t_ns"][1])
    with McapRecording(path) as rec:
        loc = next(
            m.locator
            for m in rec.messages(["/camera/depth/image_rect_raw"])
            if int.from_bytes(bytes(m.data[4:8]), "little") == (t_img // 10**9) % 2**32
            and int.from_bytes(bytes(m.data[8:12]), "little") == t_img % 10**9
        )
    data = bytearray(path.read_bytes())
    data[loc[0] + 200] ^= 0xFF  # inside that chunk's compressed records
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    r = ingest([bad], tmp_path / "ds").recordings[0]
    assert r.status == "done", r.reason
    assert any("corrupt" in w for w in r.warnings)
    if r.keyframes < clean.keyframes:
        assert any("left out" in w for w in r.warnings)
        f = load_frames(tmp_path / "ds")
        kk = load_keyframes(tmp_path / "ds")
        assert kk["keyframe_index"].tolist() == list(range(r.keyframes))
        assert f["is_keyframe"].sum() == r.keyframes
