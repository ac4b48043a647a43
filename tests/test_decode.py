"""Image and message decoding across encodings, both wire formats (ROS 1 and CDR)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import pytest

from egonav_data.errors import DecodeError
from egonav_data.recording.decode import (
    COMPRESSED,
    IMAGE,
    Deserializer,
    decode_camera_info,
    decode_color,
    decode_depth,
    decode_labels,
    decode_pose,
    image_header,
)
from egonav_data.recording.writers import Messages
from egonav_data.types import RawMessage

RNG = np.random.default_rng(3)
T_NS = 1_700_000_000_123_456_789


def _raw(m: Messages, msg: Any, msgtype: str) -> RawMessage:
    enc = "ros1" if m.ros1 else "cdr"
    return RawMessage("/t", msgtype, 5, memoryview(m.serialize(msg, msgtype)), enc, 0)


def _image(
    m: Messages, arr: np.ndarray, encoding: str, step_pad: int = 0, big: bool = False
) -> RawMessage:
    h, w = arr.shape[:2]
    a = arr.astype(arr.dtype.newbyteorder(">")) if big else arr
    rows = np.ascontiguousarray(a).view(np.uint8).reshape(h, -1)
    rows = np.concatenate([rows, np.zeros((h, step_pad), np.uint8)], axis=1)
    msg = m.T["sensor_msgs/msg/Image"](
        header=m.header(T_NS, "cam"),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=int(big),
        step=rows.shape[1],
        data=rows.reshape(-1),
    )
    return _raw(m, msg, IMAGE)


def _compressed(m: Messages, data: bytes, fmt: str) -> RawMessage:
    msg = m.T["sensor_msgs/msg/CompressedImage"](
        header=m.header(T_NS, "cam"), format=fmt, data=np.frombuffer(data, np.uint8)
    )
    return _raw(m, msg, COMPRESSED)


@pytest.fixture(params=[True, False], ids=["ros1", "cdr"])
def msgs(request: pytest.FixtureRequest) -> Messages:
    return Messages(ros1=request.param)


def test_color_encodings(msgs: Messages) -> None:
    rgb = RNG.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    np.testing.assert_array_equal(decode_color(_image(msgs, rgb, "rgb8")), rgb)
    np.testing.assert_array_equal(decode_color(_image(msgs, rgb[:, :, ::-1], "bgr8")), rgb)
    rgba = np.concatenate([rgb, np.full((5, 7, 1), 9, np.uint8)], axis=2)
    np.testing.assert_array_equal(decode_color(_image(msgs, rgba, "rgba8")), rgb)
    bgra = np.concatenate([rgb[:, :, ::-1], np.full((5, 7, 1), 9, np.uint8)], axis=2)
    np.testing.assert_array_equal(decode_color(_image(msgs, bgra, "bgra8")), rgb)
    gray = rgb[:, :, 0].copy()
    np.testing.assert_array_equal(
        decode_color(_image(msgs, gray, "mono8")), np.stack([gray] * 3, 2)
    )
    # rows padded beyond width * 3 (step > width)
    np.testing.assert_array_equal(decode_color(_image(msgs, rgb, "rgb8", step_pad=3)), rgb)
    hdr = image_header(_image(msgs, rgb, "rgb8"))
    assert (hdr.t_ns, hdr.frame_id, hdr.encoding, hdr.width, hdr.height) == (
        T_NS,
        "cam",
        "rgb8",
        7,
        5,
    )


def test_depth_encodings_and_units(msgs: Messages) -> None:
    mm = RNG.integers(0, 9000, (4, 6), dtype=np.uint16)
    np.testing.assert_allclose(
        decode_depth(_image(msgs, mm, "16UC1"), 0.001), mm / 1000.0, rtol=1e-6
    )
    np.testing.assert_allclose(
        decode_depth(_image(msgs, mm, "mono16"), 0.0002), mm * 0.0002, rtol=1e-6
    )
    np.testing.assert_allclose(
        decode_depth(_image(msgs, mm, "16UC1", big=True), 0.001), mm / 1000.0, rtol=1e-6
    )
    np.testing.assert_allclose(
        decode_depth(_image(msgs, mm, "16UC1", step_pad=4), 0.001), mm / 1000.0, rtol=1e-6
    )
    m = (mm / 1000.0).astype(np.float32)
    m[0, 0], m[0, 1], m[0, 2] = np.nan, np.inf, -1.0
    got = decode_depth(_image(msgs, m, "32FC1"), 0.001)
    assert got[0, :3].tolist() == [0.0, 0.0, 0.0]
    np.testing.assert_allclose(got[1:], m[1:])


def test_compressed_color_depth_and_labels(msgs: Messages) -> None:
    rgb = np.zeros((16, 16, 3), np.uint8)
    rgb[:, 8:] = (200, 30, 10)
    ok, png = cv2.imencode(".png", rgb[:, :, ::-1])
    assert ok
    np.testing.assert_array_equal(decode_color(_compressed(msgs, png.tobytes(), "rgb8; png")), rgb)
    ok, jpg = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 98])
    got = decode_color(_compressed(msgs, jpg.tobytes(), "jpeg"))
    assert np.abs(got.astype(int) - rgb).mean() < 3
    mm = RNG.integers(1, 5000, (8, 8), dtype=np.uint16)
    ok, dpng = cv2.imencode(".png", mm)
    header = np.zeros(12, np.uint8).tobytes()  # compressedDepth's config header
    raw = _compressed(msgs, header + dpng.tobytes(), "16UC1; compressedDepth png")
    np.testing.assert_allclose(decode_depth(raw, 0.001), mm / 1000.0, rtol=1e-6)
    labels = RNG.integers(0, 8, (6, 9), dtype=np.uint8)
    np.testing.assert_array_equal(decode_labels(_image(msgs, labels, "mono8")), labels)


def test_unsupported_and_truncated_images_are_clear_errors(msgs: Messages) -> None:
    with pytest.raises(DecodeError, match="'yuv422'.*supported: rgb8"):
        decode_color(_image(msgs, np.zeros((2, 4, 2), np.uint8), "yuv422"))
    with pytest.raises(DecodeError, match="'rgb8'.*supported: 16UC1"):
        decode_depth(_image(msgs, np.zeros((2, 2, 3), np.uint8), "rgb8"), 0.001)
    msg = _image(msgs, np.zeros((4, 4, 3), np.uint8), "rgb8")
    cut = RawMessage(msg.topic, msg.msgtype, 0, memoryview(bytes(msg.data)[:-10]), msg.encoding, 0)
    with pytest.raises(DecodeError, match="cut short|malformed"):
        decode_color(cut)
    with pytest.raises(DecodeError, match="cannot be decoded"):
        decode_color(_compressed(msgs, b"not an image", "jpeg"))


def test_pose_and_camera_info(msgs: Messages) -> None:
    de = Deserializer()
    p, q = np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, np.sin(0.2), np.cos(0.2)])
    odom = msgs.odometry(T_NS, "odom", "base_link", p, q, np.zeros(3), np.zeros(3))
    s = decode_pose(de, _raw(msgs, odom, "nav_msgs/msg/Odometry"), "header")
    assert s.t_ns == T_NS and s.position_m == (1.0, 2.0, 3.0) and s.child_frame_id == "base_link"
    assert s.orientation_xyzw == pytest.approx(tuple(q))
    s_log = decode_pose(de, _raw(msgs, odom, "nav_msgs/msg/Odometry"), "log")
    assert s_log.t_ns == 5
    ps = msgs.pose_stamped(T_NS, "map", p, q)
    assert (
        decode_pose(de, _raw(msgs, ps, "geometry_msgs/msg/PoseStamped"), "header").frame_id == "map"
    )
    info = msgs.camera_info(T_NS, "cam", 848, 480, 420.0, 421.0, 424.0, 240.0)
    intr = decode_camera_info(de, _raw(msgs, info, "sensor_msgs/msg/CameraInfo"))
    assert (intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height) == (
        420.0,
        421.0,
        424.0,
        240.0,
        848,
        480,
    )


@pytest.mark.parametrize("frame", ["", "a", "ab", "abc", "abcd", "odom_frame_1"])
def test_fast_pose_parser_equals_the_general_one(msgs: Messages, frame: str) -> None:
    """Header strings of every length: the in-place parser must find the pose where the
    general deserializer does (CDR aligns doubles to 8 bytes)."""
    from egonav_data.recording.decode import POSE_COV, POSE_STAMPED, _fast_pose

    de = Deserializer()
    p, q = np.array([1.25, -2.5, 3.0]), np.array([0.1, -0.2, 0.3, np.sqrt(0.86)])
    cov = msgs.T["geometry_msgs/msg/PoseWithCovarianceStamped"](
        header=msgs.header(T_NS, frame),
        pose=msgs.T["geometry_msgs/msg/PoseWithCovariance"](
            pose=msgs._pose(p, q), covariance=np.zeros(36)
        ),
    )
    cases = [
        (
            "nav_msgs/msg/Odometry",
            msgs.odometry(T_NS, frame, frame + "x", p, q, np.zeros(3), np.zeros(3)),
        ),
        (POSE_STAMPED, msgs.pose_stamped(T_NS, frame, p, q)),
        (POSE_COV, cov),
    ]
    for msgtype, msg in cases:
        raw = _raw(msgs, msg, msgtype)
        fast = _fast_pose(raw, "header")
        assert fast is not None
        general = de(raw)
        pose = general.pose.pose if hasattr(general.pose, "pose") else general.pose
        assert fast.position_m == (pose.position.x, pose.position.y, pose.position.z)
        assert fast.orientation_xyzw == (
            pose.orientation.x,
            pose.orientation.y,
            pose.orientation.z,
            pose.orientation.w,
        )
        assert fast.frame_id == frame and fast.t_ns == T_NS


def test_compressed_depth_of_float_depth_is_inverse_quantised(msgs: Messages) -> None:
    """image_transport's compressedDepth for 32FC1: v = A / d + B stored as 16-bit PNG."""
    import struct

    depth = np.array([[0.0, 1.0, 2.0], [4.0, 8.0, 0.5]], np.float32)
    quant_a, quant_b = 100.0, 10.0  # image_transport's defaults
    v = (
        np.where(depth > 0, quant_a / np.maximum(depth, 1e-9) + quant_b, 0)
        .round()
        .astype(np.uint16)
    )
    ok, png = cv2.imencode(".png", v)
    assert ok
    header = struct.pack("<iff", 0, quant_a, quant_b)
    got = decode_depth(_compressed(msgs, header + png.tobytes(), "32FC1; compressedDepth"), 0.001)
    want = np.where(v > 0, quant_a / (v.astype(np.float64) - quant_b), 0.0)
    np.testing.assert_allclose(got, want, rtol=1e-6)
    near = (depth > 0) & (depth <= 4)  # the format's steps grow with depth squared
    np.testing.assert_allclose(got[near], depth[near], rtol=0.02)
    assert got[0, 0] == 0.0
