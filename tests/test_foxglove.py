"""MCAP files of Foxglove schemas (protobuf and JSON) ingested as pose, image and camera roles.

Each file is written here by the `mcap` library's writer, with the Foxglove SDK's protobuf
schemas (`foxglove-schemas-protobuf`) or their JSON form, in small lz4 or uncompressed chunks
(unlike our writer's 1 MiB zstd ones): a walk of PoseInFrame poses, a FrameTransform from the
body to the camera, CameraCalibration, an RGB camera (RawImage rgb8 or CompressedImage png)
and depth (RawImage 16UC1 in mm or 32FC1 in m). The dataset is checked against what was
written: positions, intrinsics, depth values, colour and the extrinsic.
"""

from __future__ import annotations

import base64
import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set
from scipy.spatial.transform import Rotation

from egonav_data import ingest
from egonav_data.geometry import matrix
from egonav_data.recording import open_recording
from egonav_data.store.layout import Dataset, load_frames, load_keyframes
from egonav_data.store.reads import decode_png

W, H = 32, 24
START_NS = 5_000_000_000
SECONDS = 3.0
POSE_HZ, IMAGE_HZ = 50, 10
K = [20.0, 0.0, 15.5, 0.0, 21.0, 11.5, 0.0, 0.0, 1.0]
T_BC_POSITION = (0.1, -0.05, 1.4)
T_BC_ROTATION = Rotation.from_matrix([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def position_at(t_ns: int) -> np.ndarray:
    """The walk: straight and at constant speed, so that interpolation is exact."""
    s = (t_ns - START_NS) / 1e9
    return np.array([0.8 * s, 0.3 * s, 1.2])


def yaw_at(t_ns: int) -> float:
    return 0.2 * (t_ns - START_NS) / 1e9


def depth_m() -> np.ndarray:
    """(H, W) a gentle ramp from 1.0 m to 1.31 m: no edge for the cleanup to cut."""
    return (1.0 + 0.01 * np.arange(W)[None, :] + 0.0 * np.arange(H)[:, None]).astype(np.float32)


def color_rgb() -> np.ndarray:
    """(H, W, 3) a smooth colour gradient (little for JPEG to lose)."""
    x, y = np.meshgrid(np.arange(W), np.arange(H))
    return np.stack([40 + 4 * x, 60 + 5 * y, np.full_like(x, 150)], axis=2).astype(np.uint8)


# ------------------------------------------------------------------ the two encodings
def _stamp(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _xyz(v: Any) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _xyzw(q: Any) -> dict[str, float]:
    return {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}


class _Fox:
    """Writes Foxglove messages in one encoding with the mcap library's writer."""

    def __init__(self, path: Path, encoding: str) -> None:
        self.encoding = encoding
        self.fh = path.open("wb")
        compression = CompressionType.LZ4 if encoding == "protobuf" else CompressionType.NONE
        self.w = Writer(self.fh, chunk_size=48 * 1024, compression=compression)
        self.w.start(profile="", library="test-foxglove")
        self.channels: dict[str, int] = {}

    def _channel(self, topic: str, cls: Any) -> int:
        if topic not in self.channels:
            name = cls.DESCRIPTOR.full_name
            if self.encoding == "protobuf":
                data = build_file_descriptor_set(cls).SerializeToString()
                sid = self.w.register_schema(name, "protobuf", data)
            else:
                schema = {"title": name, "type": "object"}
                sid = self.w.register_schema(name, "jsonschema", json.dumps(schema).encode())
            self.channels[topic] = self.w.register_channel(topic, self.encoding, sid)
        return self.channels[topic]

    def add(self, topic: str, t_ns: int, cls: Any, fields: dict[str, Any]) -> None:
        """`fields` in the JSON form; protobuf messages are built from the same values."""
        if self.encoding == "protobuf":
            data = _to_proto(cls, fields).SerializeToString()
        else:
            data = json.dumps(_jsonable(fields)).encode()
        self.w.add_message(self._channel(topic, cls), t_ns, data, t_ns)

    def close(self) -> None:
        self.w.finish()
        self.fh.close()


def _jsonable(fields: dict[str, Any]) -> dict[str, Any]:
    return {
        k: base64.b64encode(v).decode() if isinstance(v, bytes) else v for k, v in fields.items()
    }


def _to_proto(cls: Any, fields: dict[str, Any]) -> Any:
    def vec(d: dict[str, float]) -> Vector3:
        return Vector3(**d)

    def quat(d: dict[str, float]) -> Quaternion:
        return Quaternion(**d)

    out: dict[str, Any] = {}
    for k, v in fields.items():
        if k == "timestamp":
            out[k] = Timestamp(seconds=v["sec"], nanos=v["nsec"])
        elif k == "pose":
            out[k] = Pose(position=vec(v["position"]), orientation=quat(v["orientation"]))
        elif k == "translation":
            out[k] = vec(v)
        elif k == "rotation":
            out[k] = quat(v)
        else:
            out[k] = v
    return cls(**out)


def write_foxglove(path: Path, encoding: str, depth_encoding: str, compressed_color: bool) -> Path:
    fox = _Fox(path, encoding)
    fox.add(
        "/tf",
        START_NS,
        FrameTransform,
        {
            "timestamp": _stamp(START_NS),
            "parent_frame_id": "base_link",
            "child_frame_id": "camera",
            "translation": _xyz(T_BC_POSITION),
            "rotation": _xyzw(T_BC_ROTATION.as_quat()),
        },
    )
    for role in ("color", "depth"):
        fox.add(
            f"/camera/{role}/calibration",
            START_NS,
            CameraCalibration,
            {
                "timestamp": _stamp(START_NS),
                "frame_id": "camera",
                "width": W,
                "height": H,
                "distortion_model": "plumb_bob",
                "D": [0.0] * 5,
                "K": K,
            },
        )
    depth = depth_m()
    if depth_encoding == "16UC1":
        depth_bytes, step = np.round(depth * 1000).astype("<u2").tobytes(), 2 * W
    else:
        depth_bytes, step = depth.astype("<f4").tobytes(), 4 * W
    rgb = color_rgb()
    png = cv2.imencode(".png", rgb[:, :, ::-1])[1].tobytes()
    pose_step = 1_000_000_000 // POSE_HZ
    image_every = POSE_HZ // IMAGE_HZ
    for i in range(round(SECONDS * POSE_HZ) + 1):
        t = START_NS + i * pose_step
        q = Rotation.from_euler("z", yaw_at(t)).as_quat()
        fox.add(
            "/body/pose",
            t,
            PoseInFrame,
            {
                "timestamp": _stamp(t),
                "frame_id": "world",
                "pose": {"position": _xyz(position_at(t)), "orientation": _xyzw(q)},
            },
        )
        if i % image_every:
            continue
        if compressed_color:
            color = {"timestamp": _stamp(t), "frame_id": "camera", "data": png, "format": "png"}
            fox.add("/camera/color/image", t, CompressedImage, color)
        else:
            raw = {
                "timestamp": _stamp(t),
                "frame_id": "camera",
                "width": W,
                "height": H,
                "encoding": "rgb8",
                "step": 3 * W,
                "data": rgb.tobytes(),
            }
            fox.add("/camera/color/image", t, RawImage, raw)
        fox.add(
            "/camera/depth/image",
            t,
            RawImage,
            {
                "timestamp": _stamp(t),
                "frame_id": "camera",
                "width": W,
                "height": H,
                "encoding": depth_encoding,
                "step": step,
                "data": depth_bytes,
            },
        )
    # a channel in an encoding no reader of ours knows: it must be named, never dropped unsaid
    sid = fox.w.register_schema("foxglove.PointCloud", "flatbuffer", b"\x00\x01")
    cid = fox.w.register_channel("/lidar/points", "flatbuffer", sid)
    for k in range(3):
        fox.w.add_message(cid, START_NS + k, b"\x00" * 16, START_NS + k)
    fox.close()
    return path


VARIANTS = [
    ("protobuf", "16UC1", False),
    ("protobuf", "32FC1", True),
    ("json", "16UC1", True),
    ("json", "32FC1", False),
]


@pytest.mark.parametrize(("encoding", "depth_encoding", "compressed_color"), VARIANTS)
def test_foxglove_recording_ingests_as_written(
    tmp_path: Path, encoding: str, depth_encoding: str, compressed_color: bool
) -> None:
    src = write_foxglove(tmp_path / "fox.mcap", encoding, depth_encoding, compressed_color)
    report = ingest([src], tmp_path / "ds")
    (r,) = report.recordings
    assert r.status == "done", r.reason
    assert r.dropped.total() == 0
    # the unreadable channel is named with its message count
    (lidar,) = [w for w in r.warnings if "/lidar/points" in w]
    assert "3 message(s)" in lidar and "'flatbuffer'" in lidar
    assert "/lidar/points" in report.summary()

    frames = load_frames(tmp_path / "ds")
    assert len(frames["t_ns"]) == round(SECONDS * 20) + 1
    want = np.array([position_at(int(t)) for t in frames["t_ns"]])
    np.testing.assert_allclose(frames["position_m"], want, atol=1e-9)
    yaw = Rotation.from_quat(frames["orientation_xyzw"]).as_euler("xyz")[:, 2]
    np.testing.assert_allclose(yaw, [yaw_at(int(t)) for t in frames["t_ns"]], atol=1e-9)

    marker = Dataset.open(tmp_path / "ds").markers()["fox"]
    t_bc = matrix(np.array(T_BC_POSITION), T_BC_ROTATION.as_quat())
    np.testing.assert_allclose(
        np.array(marker["camera"]["T_body_camera"]).reshape(4, 4), t_bc, atol=1e-12
    )
    assert not marker["camera"]["depth_registered"]

    kf = load_keyframes(tmp_path / "ds", images=True)
    assert len(kf["frame_index"]) >= 1
    assert kf["fx"][0] == K[0] and kf["fy"][0] == K[4]
    assert kf["cx"][0] == K[2] and kf["cy"][0] == K[5]
    assert (kf["width"][0], kf["height"][0]) == (W, H)
    for t_img, t_wc in zip(kf["image_t_ns"], kf["T_world_camera"], strict=True):
        q = Rotation.from_euler("z", yaw_at(int(t_img))).as_quat()
        np.testing.assert_allclose(t_wc, matrix(position_at(int(t_img)), q) @ t_bc, atol=1e-9)
    depth_mm = decode_png(kf["depth_png_mm"][0])
    assert depth_mm is not None
    np.testing.assert_array_equal(depth_mm, np.round(depth_m() * 1000).astype(np.uint16))
    color = cv2.imdecode(np.frombuffer(kf["color_jpeg"][0], np.uint8), cv2.IMREAD_COLOR)
    assert np.abs(color[:, :, ::-1].astype(int) - color_rgb()).max() <= 12


def test_foxglove_topics_and_transform_values(tmp_path: Path) -> None:
    """The reader's view of one file: topic types, and the values of a pose, a transform and
    a depth image straight from the decoder."""
    from egonav_data.recording.decode import (
        Deserializer,
        decode_camera_info,
        decode_depth,
        decode_pose,
        decode_transforms,
    )

    src = write_foxglove(tmp_path / "fox.mcap", "json", "32FC1", False)
    with open_recording(src) as rec:
        types = {t.name: t.msgtype for t in rec.topics()}
        assert types["/body/pose"] == "foxglove.PoseInFrame"
        assert types["/tf"] == "foxglove.FrameTransform"
        assert "/lidar/points" not in types
        de = Deserializer()
        msgs = {m.topic: m for m in rec.messages(None)}
    pose = decode_pose(de, msgs["/body/pose"], "header")
    assert pose.frame_id == "world"
    np.testing.assert_allclose(pose.position_m, position_at(pose.t_ns))
    (tr,) = decode_transforms(de, msgs["/tf"], "header")
    assert (tr.frame_id, tr.child_frame_id, tr.t_ns) == ("base_link", "camera", START_NS)
    np.testing.assert_allclose(tr.position_m, T_BC_POSITION)
    cam = decode_camera_info(de, msgs["/camera/depth/calibration"])
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height) == (20, 21, 15.5, 11.5, W, H)
    np.testing.assert_array_equal(decode_depth(msgs["/camera/depth/image"], 0.001), depth_m())
