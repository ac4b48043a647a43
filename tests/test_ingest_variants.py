"""Recordings as robots write them in other ways: ROS 1 in MCAP, compressed images, joints."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from mcap.writer import Writer as McapWriter

from egonav_data import Dataset, ingest, load_frames, load_keyframes
from egonav_data.recording.writers import Messages
from egonav_data.stages.depth import decode_depth_png
from egonav_data.store.layout import decode_color_jpeg

from .rigs import OPT, T0, add_odom, camera_rig


def _walk(n: int = 300, hz: float = 100.0) -> list[tuple[int, np.ndarray]]:
    return [(T0 + round(i / hz * 1e9), np.array([i / hz, 0.0, 1.2])) for i in range(n)]


def _scene(w: int = 64, h: int = 48) -> tuple[np.ndarray, np.ndarray]:
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[:, : w // 2] = (200, 40, 40)
    rgb[:, w // 2 :] = (40, 40, 200)
    depth = np.full((h, w), 3000, np.uint16)
    return rgb, depth


def test_ros1_messages_in_mcap(tmp_path: Path) -> None:
    m = Messages(ros1=True)
    path = tmp_path / "ros1.mcap"
    rgb, depth = _scene()
    with path.open("wb") as fh:
        w = McapWriter(fh)
        w.start(profile="ros1", library="test")
        ids: dict[str, int] = {}

        def add(topic: str, msgtype: str, t: int, msg: object) -> None:
            if topic not in ids:
                short = msgtype.replace("/msg/", "/")
                sid = w.register_schema(short, "ros1msg", m.definition(msgtype).encode())
                ids[topic] = w.register_channel(topic, "ros1", sid)
            w.add_message(ids[topic], t, m.serialize(msg, msgtype), t)

        add(
            "/tf_static",
            "tf2_msgs/msg/TFMessage",
            T0,
            m.tf(T0, [("base_link", "cam", np.zeros(3), OPT)]),
        )
        for i, (t, p) in enumerate(_walk()):
            add(
                "/odom",
                "nav_msgs/msg/Odometry",
                t,
                m.odometry(
                    t, "odom", "base_link", p, np.array([0, 0, 0, 1.0]), np.zeros(3), np.zeros(3)
                ),
            )
            if i % 10 == 0:
                add(
                    "/camera/color/camera_info",
                    "sensor_msgs/msg/CameraInfo",
                    t,
                    m.camera_info(t, "cam", 64, 48, 50.0, 50.0, 32.0, 24.0),
                )
                add(
                    "/camera/color/image_raw",
                    "sensor_msgs/msg/Image",
                    t,
                    m.image(t, "cam", rgb, "rgb8"),
                )
                add(
                    "/camera/depth/image_rect_raw",
                    "sensor_msgs/msg/Image",
                    t,
                    m.image(t, "cam", depth, "16UC1"),
                )
        w.finish()
    rec = ingest([path], tmp_path / "ds").recordings[0]
    assert rec.status == "done", rec.reason
    f = load_frames(tmp_path / "ds")
    np.testing.assert_allclose(f["position_m"][:, 0], (f["t_ns"] - T0) / 1e9, atol=1e-9)
    k = load_keyframes(tmp_path / "ds", images=True)
    assert len(k["t_ns"]) == 3  # at 0, 1.0+ and 2.0+ m
    np.testing.assert_allclose(decode_depth_png(k["depth_png_mm"][0])[5:-5, 5:25], 3.0)


def test_compressed_colour_and_depth_and_joint_states(tmp_path: Path) -> None:
    path = tmp_path / "compressed.mcap"
    rgb, depth = _scene()
    ok, jpg = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
    ok2, png = cv2.imencode(".png", depth)
    assert ok and ok2
    names = ["hip_l", "knee_l", "hip_r", "knee_r"]
    with camera_rig(path) as w:
        m = w.msgs
        for i, (t, p) in enumerate(_walk()):
            add_odom(w, t, p)
            w.add(
                "/joint_states",
                "sensor_msgs/msg/JointState",
                t,
                m.joint_state(t, names, np.array([0.1, 0.2, 0.3, 0.4]) * (1 + (t - T0) / 1e9)),
            )
            if i % 10 == 0:
                info = m.camera_info(t, "cam", 64, 48, 50.0, 50.0, 32.0, 24.0)
                w.add("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", t, info)
                cimg = m.T["sensor_msgs/msg/CompressedImage"](
                    header=m.header(t, "cam"),
                    format="rgb8; jpeg compressed bgr8",
                    data=np.frombuffer(jpg.tobytes(), np.uint8),
                )
                w.add(
                    "/camera/color/image_raw/compressed", "sensor_msgs/msg/CompressedImage", t, cimg
                )
                dimg = m.T["sensor_msgs/msg/CompressedImage"](
                    header=m.header(t, "cam"),
                    format="16UC1; compressedDepth png",
                    data=np.frombuffer(bytes(12) + png.tobytes(), np.uint8),
                )
                w.add(
                    "/camera/aligned_depth_to_color/image_raw/compressedDepth",
                    "sensor_msgs/msg/CompressedImage",
                    t,
                    dimg,
                )
    rec = ingest([path], tmp_path / "ds").recordings[0]
    assert rec.status == "done", rec.reason
    k = load_keyframes(tmp_path / "ds", images=True)
    assert len(k["t_ns"]) == 3
    got = decode_color_jpeg(k["color_jpeg"][0])
    assert np.abs(got.astype(int) - rgb).mean() < 4
    assert np.median(decode_depth_png(k["depth_png_mm"][0])) == 3.0
    f = load_frames(tmp_path / "ds")
    j = f["joint_positions_rad"]
    assert j.shape == (len(f["t_ns"]), 4)
    s = (f["t_ns"] - T0) / 1e9
    np.testing.assert_allclose(j[:, 1], 0.2 * (1 + s), atol=1e-9)
    marker = Dataset.open(tmp_path / "ds").marker("compressed")
    assert marker is not None and marker["joint_names"] == names
    assert marker["roles"]["depth"].endswith("compressedDepth")
