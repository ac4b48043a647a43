"""MCAP files of Foxglove schemas (protobuf, JSON, ROS 2 CDR) ingested as pose, image and camera
roles.

Each file is written here by the `mcap` library's writer, with the Foxglove SDK's protobuf
schemas (`foxglove-schemas-protobuf`), their JSON form, or ROS 2's `foxglove_msgs` in CDR
(serialized by rosbags, defined by a `ros2msg` or a `ros2idl` schema), in small lz4, zstd or
uncompressed chunks (unlike our writer's 1 MiB zstd ones): a walk of PoseInFrame poses, a
FrameTransform from the body to the camera, CameraCalibration, an RGB camera (RawImage rgb8 or
CompressedImage png) and depth (RawImage 16UC1 in mm or 32FC1 in m). The dataset is checked
against what was written: positions, intrinsics, depth values, colour and the extrinsic.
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
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Odometry_pb2 import Odometry
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set
from scipy.spatial.transform import Rotation

from egonav_data import IngestConfig, ingest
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


# ROS 2's foxglove_msgs, as the package defines them, and the dependencies a schema carries
ROS_MSG = {
    "foxglove_msgs/msg/PoseInFrame": "builtin_interfaces/Time timestamp\nstring frame_id\n"
    "geometry_msgs/Pose pose\n",
    "foxglove_msgs/msg/FrameTransform": "builtin_interfaces/Time timestamp\n"
    "string parent_frame_id\nstring child_frame_id\ngeometry_msgs/Vector3 translation\n"
    "geometry_msgs/Quaternion rotation\n",
    "foxglove_msgs/msg/RawImage": "builtin_interfaces/Time timestamp\nstring frame_id\n"
    "uint32 width\nuint32 height\nstring encoding\nuint32 step\nuint8[] data\n",
    "foxglove_msgs/msg/CompressedImage": "builtin_interfaces/Time timestamp\nstring frame_id\n"
    "uint8[] data\nstring format\n",
    "foxglove_msgs/msg/CameraCalibration": "builtin_interfaces/Time timestamp\n"
    "string frame_id\nuint32 width\nuint32 height\nstring distortion_model\nfloat64[] d\n"
    "float64[9] k\nfloat64[9] r\nfloat64[12] p\n",
}
ROS_DEPS = {
    "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec\n",
    "geometry_msgs/msg/Pose": "geometry_msgs/Point position\n"
    "geometry_msgs/Quaternion orientation\n",
    "geometry_msgs/msg/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
}
IDL_TYPES = {"float64": "double", "uint32": "uint32", "int32": "int32", "uint8": "uint8"}
SEP = "=" * 80


def _idl_struct(name: str, text: str) -> str:
    """One msg definition as the IDL that rosidl generates for it."""
    pkg, _msg, short = name.split("/")
    fields = []
    for line in text.strip().splitlines():
        kind, field = line.split()
        array = None
        if kind.endswith("]"):
            kind, size = kind[:-1].split("[")
            array = size
        if "/" in kind:
            p, t = kind.split("/")
            kind = f"{p}::msg::{t}"
        else:
            kind = IDL_TYPES.get(kind, kind)
        if array is None:
            fields.append(f"      {kind} {field};")
        elif array:
            fields.append(f"      {kind} {field}[{array}];")
        else:
            fields.append(f"      sequence<{kind}> {field};")
    body = "\n".join(fields)
    return f"module {pkg} {{\n  module msg {{\n    struct {short} {{\n{body}\n    }};\n  }};\n}};\n"


def _ros_schema(name: str, encoding: str) -> str:
    """A ros2msg or ros2idl schema: the type's definition, then its dependencies'."""
    deps = ["builtin_interfaces/msg/Time"] + [
        d for d in ROS_DEPS if d.startswith("geometry_msgs") and d.split("/")[-1] in ROS_MSG[name]
    ]
    if "Pose pose" in ROS_MSG[name]:
        deps += ["geometry_msgs/msg/Point", "geometry_msgs/msg/Quaternion"]
    if encoding == "ros2msg":
        parts = [ROS_MSG[name]] + [
            f"{SEP}\nMSG: {d.replace('/msg/', '/')}\n{ROS_DEPS[d]}" for d in dict.fromkeys(deps)
        ]
    else:
        parts = [_idl_struct(name, ROS_MSG[name])] + [
            f"{SEP}\nIDL: {d}\n{_idl_struct(d, ROS_DEPS[d])}" for d in dict.fromkeys(deps)
        ]
    return "\n".join(parts)


def _ros_store() -> Any:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.LATEST)
    for name, text in ROS_MSG.items():
        store.register(get_types_from_msg(text, name))
    return store


def _to_ros(store: Any, name: str, fields: dict[str, Any]) -> Any:
    """The JSON-form `fields` as a rosbags message of `name` (K and D are k and d)."""
    t = store.types
    vec = t["geometry_msgs/msg/Vector3"]
    out: dict[str, Any] = {}
    for k, v in fields.items():
        if k == "timestamp":
            out[k] = t["builtin_interfaces/msg/Time"](sec=v["sec"], nanosec=v["nsec"])
        elif k == "pose":
            out[k] = t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](**v["position"]),
                orientation=t["geometry_msgs/msg/Quaternion"](**v["orientation"]),
            )
        elif k == "translation":
            out[k] = vec(**v)
        elif k == "rotation":
            out[k] = t["geometry_msgs/msg/Quaternion"](**v)
        elif k == "data":
            out[k] = np.frombuffer(v, np.uint8)
        elif k in ("K", "D"):
            out[k.lower()] = np.asarray(v, np.float64)
        else:
            out[k] = v
    if name.endswith("CameraCalibration"):
        out["r"], out["p"] = np.eye(3).reshape(-1), np.zeros(12)
    return t[name](**out)


class _Fox:
    """Writes Foxglove messages in one encoding with the mcap library's writer: protobuf,
    json, or ros2msg / ros2idl (ROS 2's foxglove_msgs in CDR)."""

    def __init__(self, path: Path, encoding: str) -> None:
        self.encoding = encoding
        self.fh = path.open("wb")
        compression = {"protobuf": CompressionType.LZ4, "ros2idl": CompressionType.ZSTD}.get(
            encoding, CompressionType.NONE
        )
        self.w = Writer(self.fh, chunk_size=48 * 1024, compression=compression)
        self.w.start(profile="ros2" if encoding.startswith("ros2") else "", library="test-fox")
        self.channels: dict[str, int] = {}
        self.store = _ros_store() if encoding.startswith("ros2") else None

    def _channel(self, topic: str, cls: Any) -> int:
        if topic not in self.channels:
            name = cls.DESCRIPTOR.full_name
            if self.store is not None:
                ros = "foxglove_msgs/msg/" + name.split(".")[1]
                sid = self.w.register_schema(
                    ros, self.encoding, _ros_schema(ros, self.encoding).encode()
                )
                self.channels[topic] = self.w.register_channel(topic, "cdr", sid)
                return self.channels[topic]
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
        if self.store is not None:
            ros = "foxglove_msgs/msg/" + cls.DESCRIPTOR.full_name.split(".")[1]
            data = bytes(self.store.serialize_cdr(_to_ros(self.store, ros, fields), ros))
        elif self.encoding == "protobuf":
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


def write_foxglove(
    path: Path,
    encoding: str,
    depth_encoding: str,
    compressed_color: bool,
    pose_as: str = "pose_in_frame",
) -> Path:
    """`pose_as`: the body's pose as PoseInFrame on /body/pose, as Odometry on /body/odom, or
    (JSON only) as FrameTransforms world -> base_link on /tf, the extrinsic then a
    FrameTransforms on /tf_static."""
    fox = _Fox(path, encoding)
    extrinsic = {
        "timestamp": _stamp(START_NS),
        "parent_frame_id": "base_link",
        "child_frame_id": "camera",
        "translation": _xyz(T_BC_POSITION),
        "rotation": _xyzw(T_BC_ROTATION.as_quat()),
    }
    if pose_as == "frame_transforms":
        fox.add("/tf_static", START_NS, FrameTransforms, {"transforms": [extrinsic]})
    else:
        fox.add("/tf", START_NS, FrameTransform, extrinsic)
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
        pose = {"position": _xyz(position_at(t)), "orientation": _xyzw(q)}
        if pose_as == "odometry":
            odom = {"timestamp": _stamp(t), "frame_id": "world", "body_frame_id": "base_link"}
            fox.add("/body/odom", t, Odometry, {**odom, "pose": pose})
        elif pose_as == "frame_transforms":
            edge = {
                "timestamp": _stamp(t),
                "parent_frame_id": "world",
                "child_frame_id": "base_link",
                "translation": pose["position"],
                "rotation": pose["orientation"],
            }
            fox.add("/tf", t, FrameTransforms, {"transforms": [edge]})
        else:
            fox.add(
                "/body/pose",
                t,
                PoseInFrame,
                {"timestamp": _stamp(t), "frame_id": "world", "pose": pose},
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
    ("ros2msg", "16UC1", True),
    ("ros2idl", "32FC1", False),
]


@pytest.mark.parametrize(
    ("encoding", "depth_encoding", "compressed_color", "pose_as"),
    [(*v, "pose_in_frame") for v in VARIANTS]
    + [("protobuf", "16UC1", False, "odometry"), ("json", "32FC1", True, "frame_transforms")],
)
def test_foxglove_recording_ingests_as_written(
    tmp_path: Path, encoding: str, depth_encoding: str, compressed_color: bool, pose_as: str
) -> None:
    src = write_foxglove(tmp_path / "fox.mcap", encoding, depth_encoding, compressed_color, pose_as)
    cfg = IngestConfig(pose_frame="base_link") if pose_as == "frame_transforms" else None
    report = ingest([src], tmp_path / "ds", cfg)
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


def test_foxglove_msgs_in_a_ros2_bag_give_the_mcaps_dataset(tmp_path: Path) -> None:
    """ROS 2's foxglove_msgs in a sqlite3 bag written by rosbags' writer (the definitions in
    the bag's own tables): the same topics and the same dataset as the MCAP they came from."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Writer as Rosbag2Writer

    src = write_foxglove(tmp_path / "fox.mcap", "ros2msg", "16UC1", False)
    store = _ros_store()
    bag = tmp_path / "bag" / "fox"
    bag.parent.mkdir()
    with src.open("rb") as f, Rosbag2Writer(bag, version=8) as w:
        conns: dict[str, Any] = {}
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if channel.message_encoding != "cdr":
                continue
            if channel.topic not in conns:
                conns[channel.topic] = w.add_connection(channel.topic, schema.name, typestore=store)
            w.write(conns[channel.topic], message.log_time, message.data)
    with open_recording(bag) as rec:
        types = {t.name: t.msgtype for t in rec.topics()}
    assert types["/body/pose"] == "foxglove.PoseInFrame"
    assert types["/camera/depth/image"] == "foxglove.RawImage"
    for path, out in ((src, "ds_mcap"), (bag, "ds_bag")):
        (r,) = ingest([path], tmp_path / out).recordings
        assert r.status == "done" and r.dropped.total() == 0, r.reason
    a, b = load_frames(tmp_path / "ds_mcap"), load_frames(tmp_path / "ds_bag")
    assert len(a["t_ns"]) == round(SECONDS * 20) + 1
    for name in ("t_ns", "position_m", "orientation_xyzw"):
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    ka = load_keyframes(tmp_path / "ds_mcap", images=True)
    kb = load_keyframes(tmp_path / "ds_bag", images=True)
    for name in ("frame_index", "T_world_camera", "depth_png_mm", "fx", "cy"):
        np.testing.assert_array_equal(ka[name], kb[name], err_msg=name)
