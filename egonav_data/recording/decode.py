"""Messages to values: poses, transforms, camera models, image headers, image pixels.

Small messages go through rosbags' typestores (ROS 1 and ROS 2). Images are parsed by hand: the
header alone for every image (to learn when it was taken, without copying the pixels), the
pixels only for the few images a keyframe keeps. Foxglove schemas (protobuf, JSON, or the
ROS 2 `foxglove_msgs` in CDR: see `foxglove.py`) are decoded by their codec and read through
the same functions. Definitions a recording carries may be `msg` text or IDL (`ros2idl`).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from rosbags.typesys import Stores, get_typestore

from ..errors import DecodeError
from ..types import CameraIntrinsics, RawMessage
from . import foxglove as fg
from .base import ros_types
from .foxglove import EncodedMessage
from .native import NativeCameraInfo, NativeImage, NativePose

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"
TRANSFORM = "geometry_msgs/msg/Transform"
TF = "tf2_msgs/msg/TFMessage"
JOINT_STATE = "sensor_msgs/msg/JointState"
FLOAT32 = "std_msgs/msg/Float32"
POSE_TYPES = (
    ODOMETRY,
    POSE_STAMPED,
    POSE_COV,
    TRANSFORM_STAMPED,
    "egonav/msg/Pose",
    fg.POSE_IN_FRAME,
    fg.ODOMETRY,
)
IMAGE_TYPES = (IMAGE, COMPRESSED, "egonav/msg/ImageFile", fg.RAW_IMAGE, fg.COMPRESSED_IMAGE)
COMPRESSED_TYPES = (COMPRESSED, fg.COMPRESSED_IMAGE)
CAMERA_INFO_TYPES = (CAMERA_INFO, fg.CAMERA_CALIBRATION)
TF_TYPES = (TF, fg.FRAME_TRANSFORM, fg.FRAME_TRANSFORMS)
"""Streams of named parent -> child transforms (a tf tree)."""

COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "8UC3", "8UC1")
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")
LABEL_ENCODINGS = ("mono8", "8UC1")


class Deserializer:
    """Messages to rosbags dataclasses, standard types first, else the recording's definitions.

    definitions: msgtype -> message definition text (ROS 1 `message_definition` or an MCAP
    `ros2msg`/`ros1msg` schema), used for types the standard stores lack (e.g. ROS 1 tf2_msgs).
    """

    def __init__(self, definitions: dict[str, str] | None = None) -> None:
        self.ros2 = get_typestore(Stores.LATEST)
        self.ros1 = get_typestore(Stores.ROS1_NOETIC)
        self.definitions = definitions or {}
        self._tried: set[tuple[str, str]] = set()

    def _ensure(self, msgtype: str, encoding: str) -> None:
        store = self.ros2 if encoding == "cdr" else self.ros1
        key = (msgtype, encoding)
        if msgtype in store.types or key in self._tried:
            return
        self._tried.add(key)
        text = self.definitions.get(msgtype)
        if text:
            try:
                store.register(ros_types(text, msgtype))
            except Exception:  # an unparsable definition: the type stays unknown
                return

    def __call__(self, msg: RawMessage) -> Any:
        """The message as a rosbags dataclass, a protobuf message or JSON object (Foxglove),
        or the native payload."""
        if msg.encoding == "native":
            if isinstance(msg.data, EncodedMessage):
                try:
                    return msg.data.decode()
                except DecodeError as exc:
                    raise DecodeError(f"{msg.topic!r}: {exc}") from None
            return msg.data
        self._ensure(msg.msgtype, msg.encoding)
        try:
            if msg.encoding == "cdr":
                return self.ros2.deserialize_cdr(bytes(msg.data), msg.msgtype)
            return self.ros1.deserialize_ros1(bytes(msg.data), msg.msgtype)
        except KeyError:
            raise DecodeError(
                f"message type {msg.msgtype!r} on {msg.topic!r} is neither a standard ROS type "
                "nor defined in the recording"
            ) from None
        except Exception as exc:
            raise DecodeError(f"cannot decode a {msg.msgtype} on {msg.topic!r}: {exc}") from exc


def stamp_ns(header: Any) -> int:
    s = header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def message_time(msg: RawMessage, header_ns: int | None, time_source: str) -> int:
    """header.stamp where present and non-zero (and asked for), else the log time."""
    if time_source == "header" and header_ns:
        return header_ns
    return msg.log_time_ns


@dataclass(frozen=True, slots=True)
class PoseSample:
    """One pose: T_W_B at t_ns. position_m (3,), orientation_xyzw (4,)."""

    t_ns: int
    position_m: tuple[float, float, float]
    orientation_xyzw: tuple[float, float, float, float]
    frame_id: str = ""
    child_frame_id: str = ""


def _xyz(v: Any) -> tuple[float, float, float]:
    return (float(v.x), float(v.y), float(v.z))


def _xyzw(q: Any) -> tuple[float, float, float, float]:
    return (float(q.x), float(q.y), float(q.z), float(q.w))


_SEVEN = struct.Struct("<7d")


def _fast_pose(msg: RawMessage, time_source: str) -> PoseSample | None:
    """Odometry, PoseStamped and PoseWithCovarianceStamped parsed in place (they start with a
    header, [child_frame_id,] then the pose), ten times faster than a general deserializer;
    None where the layout is not the expected one, so the general path takes over."""
    mt = msg.msgtype
    if mt not in (ODOMETRY, POSE_STAMPED, POSE_COV) or msg.encoding == "native":
        return None
    buf = memoryview(msg.data)
    try:
        if msg.encoding == "cdr":
            if buf[1] != 1:  # big-endian CDR: leave it to the general path
                return None
            sec, nsec = struct.unpack_from("<iI", buf, 4)
            frame, o = _cdr_string(buf, 12, "<")
            child = ""
            if mt == ODOMETRY:
                child, o = _cdr_string(buf, _align(o, 4), "<")
            o = _align(o, 8)
        else:
            _seq, sec, nsec, n = struct.unpack_from("<IIII", buf, 0)
            frame = bytes(buf[16 : 16 + n]).decode("utf-8", "replace")
            o = 16 + n
            child = ""
            if mt == ODOMETRY:
                (n,) = struct.unpack_from("<I", buf, o)
                child = bytes(buf[o + 4 : o + 4 + n]).decode("utf-8", "replace")
                o += 4 + n
        px, py, pz, qx, qy, qz, qw = _SEVEN.unpack_from(buf, o)
    except (struct.error, IndexError):
        return None
    t = message_time(msg, sec * 1_000_000_000 + nsec, time_source)
    return PoseSample(t, (px, py, pz), (qx, qy, qz, qw), frame, child)


def decode_pose(de: Deserializer, msg: RawMessage, time_source: str) -> PoseSample:
    """A pose message of any supported type (not TFMessage: see `decode_transforms`)."""
    fast = _fast_pose(msg, time_source)
    if fast is not None:
        return fast
    m = de(msg)
    if isinstance(m, NativePose):
        p, q = m.position_m, m.orientation_xyzw
        return PoseSample(msg.log_time_ns, (p[0], p[1], p[2]), (q[0], q[1], q[2], q[3]))
    mt = msg.msgtype
    if mt in (fg.POSE_IN_FRAME, fg.ODOMETRY):
        pose = fg.field(m, "pose")
        return PoseSample(
            message_time(msg, fg.stamp_ns(m), time_source),
            fg.vector3(fg.field(pose, "position")),
            fg.quaternion(fg.field(pose, "orientation")),
            str(fg.field(m, "frame_id", "")),
            str(fg.field(m, "body_frame_id", "")),
        )
    if mt == ODOMETRY:
        pose, child = m.pose.pose, m.child_frame_id
        pos, rot = _xyz(pose.position), _xyzw(pose.orientation)
    elif mt == POSE_STAMPED:
        pos, rot, child = _xyz(m.pose.position), _xyzw(m.pose.orientation), ""
    elif mt == POSE_COV:
        pos, rot, child = _xyz(m.pose.pose.position), _xyzw(m.pose.pose.orientation), ""
    elif mt == TRANSFORM_STAMPED:
        pos, rot = _xyz(m.transform.translation), _xyzw(m.transform.rotation)
        child = m.child_frame_id
    else:
        raise DecodeError(f"{msg.topic!r}: {mt} is not a pose type ({', '.join(POSE_TYPES)})")
    t = message_time(msg, stamp_ns(m.header), time_source)
    return PoseSample(t, pos, rot, str(m.header.frame_id), str(child))


def decode_transforms(de: Deserializer, msg: RawMessage, time_source: str) -> list[PoseSample]:
    """Every transform of a TFMessage (or a bare Transform, stamped with the log time)."""
    m = de(msg)
    if msg.msgtype == TRANSFORM:
        return [PoseSample(msg.log_time_ns, _xyz(m.translation), _xyzw(m.rotation))]
    if msg.msgtype in (fg.FRAME_TRANSFORM, fg.FRAME_TRANSFORMS):
        edges = fg.field(m, "transforms", []) if msg.msgtype == fg.FRAME_TRANSFORMS else [m]
        return [
            PoseSample(
                message_time(msg, fg.stamp_ns(e), time_source),
                fg.vector3(fg.field(e, "translation")),
                fg.quaternion(fg.field(e, "rotation")),
                str(fg.field(e, "parent_frame_id", "")),
                str(fg.field(e, "child_frame_id", "")),
            )
            for e in edges
        ]
    out = []
    for tr in m.transforms:
        t = message_time(msg, stamp_ns(tr.header), time_source)
        out.append(
            PoseSample(
                t,
                _xyz(tr.transform.translation),
                _xyzw(tr.transform.rotation),
                str(tr.header.frame_id),
                str(tr.child_frame_id),
            )
        )
    return out


def decode_camera_info(de: Deserializer, msg: RawMessage) -> CameraIntrinsics:
    m = de(msg)
    if isinstance(m, NativeCameraInfo):
        return m.intrinsics
    if msg.msgtype == fg.CAMERA_CALIBRATION:  # K and D; k and d in ROS 2's foxglove_msgs
        k = np.asarray(list(fg.field(m, "K", None) or fg.field(m, "k", [])), dtype=np.float64)
        d = np.asarray(list(fg.field(m, "D", None) or fg.field(m, "d", [])), dtype=np.float64)
        width, height = int(fg.field(m, "width", 0)), int(fg.field(m, "height", 0))
    else:
        k = np.asarray(getattr(m, "k", None) if hasattr(m, "k") else m.K, dtype=np.float64)
        d = np.asarray(getattr(m, "d", None) if hasattr(m, "d") else m.D, dtype=np.float64)
        width, height = int(m.width), int(m.height)
    if k.shape != (9,) or k[0] <= 0 or k[4] <= 0:
        raise DecodeError(f"camera_info on {msg.topic!r} has no valid K matrix: {k.tolist()}")
    return CameraIntrinsics(
        float(k[0]),
        float(k[4]),
        float(k[2]),
        float(k[5]),
        width,
        height,
        tuple(float(v) for v in d),
    )


def decode_float(de: Deserializer, msg: RawMessage) -> float:
    return float(de(msg).data)


@dataclass(frozen=True)
class ImageHeader:
    """What an image message says of itself, parsed without copying its pixels."""

    t_ns: int
    frame_id: str
    encoding: str
    """Image encoding (`rgb8`, `16UC1`, ...) or, for CompressedImage, its `format` string."""
    compressed: bool
    height: int = 0
    width: int = 0


def _cdr_string(buf: memoryview, off: int, endian: str) -> tuple[str, int]:
    (n,) = struct.unpack_from(endian + "I", buf, off)
    s = bytes(buf[off + 4 : off + 4 + n]).rstrip(b"\0").decode("utf-8", "replace")
    return s, off + 4 + n


def _align(off: int, n: int) -> int:
    """CDR alignment, counted from the body's start (byte 4)."""
    return 4 + ((off - 4 + n - 1) // n) * n


def _parse_image(
    msg: RawMessage, header_only: bool = False
) -> tuple[ImageHeader, int, bool, memoryview]:
    """(header, step, is_bigendian, pixel bytes) of a raw sensor_msgs Image or CompressedImage.

    With `header_only` the payload may be cut after the header (a peeked message) and the
    pixel bytes returned are whatever is there."""
    if isinstance(msg.data, EncodedMessage):
        return _parse_foxglove_image(msg, header_only)
    buf = memoryview(msg.data)
    compressed = msg.msgtype == COMPRESSED
    try:
        if msg.encoding == "cdr":
            endian = "<" if buf[1] == 1 else ">"
            sec, nsec = struct.unpack_from(endian + "iI", buf, 4)
            frame_id, o = _cdr_string(buf, 12, endian)
            if compressed:
                fmt, o = _cdr_string(buf, _align(o, 4), endian)
                o = _align(o, 4)
                (n,) = struct.unpack_from(endian + "I", buf, o)
                hdr = ImageHeader(sec * 1_000_000_000 + nsec, frame_id, fmt, True)
                return hdr, 0, False, buf[o + 4 : o + 4 + n]
            o = _align(o, 4)
            h, w = struct.unpack_from(endian + "II", buf, o)
            enc, o = _cdr_string(buf, o + 8, endian)
            big = bool(buf[o])
            o = _align(o + 1, 4)
            step, n = struct.unpack_from(endian + "II", buf, o)
            pixels = buf[o + 8 : o + 8 + n]
        else:
            _seq, sec, nsec = struct.unpack_from("<III", buf, 0)
            (fl,) = struct.unpack_from("<I", buf, 12)
            frame_id = bytes(buf[16 : 16 + fl]).decode("utf-8", "replace")
            o = 16 + fl
            if compressed:
                (fl2,) = struct.unpack_from("<I", buf, o)
                fmt = bytes(buf[o + 4 : o + 4 + fl2]).decode()
                o += 4 + fl2
                (n,) = struct.unpack_from("<I", buf, o)
                hdr = ImageHeader(sec * 1_000_000_000 + nsec, frame_id, fmt, True)
                return hdr, 0, False, buf[o + 4 : o + 4 + n]
            h, w, el = struct.unpack_from("<III", buf, o)
            enc = bytes(buf[o + 12 : o + 12 + el]).decode()
            o += 12 + el
            big = bool(buf[o])
            step, n = struct.unpack_from("<II", buf, o + 1)
            pixels = buf[o + 9 : o + 9 + n]
    except (struct.error, IndexError, UnicodeDecodeError) as exc:
        raise DecodeError(f"malformed image message on {msg.topic!r}: {exc}") from None
    if not header_only and (len(pixels) < step * h or step < w):
        raise DecodeError(
            f"image on {msg.topic!r} is cut short: {len(pixels)} bytes for {h} rows of {step}"
        )
    return ImageHeader(sec * 1_000_000_000 + nsec, frame_id, enc, False, h, w), step, big, pixels


def _parse_foxglove_image(
    msg: RawMessage, header_only: bool
) -> tuple[ImageHeader, int, bool, memoryview]:
    """A foxglove.RawImage (little-endian rows of `step` bytes) or CompressedImage."""
    try:
        m = msg.data.decode()
    except DecodeError as exc:
        raise DecodeError(f"malformed image message on {msg.topic!r}: {exc}") from None
    t, frame_id = fg.stamp_ns(m), str(fg.field(m, "frame_id", ""))
    pixels = memoryview(fg.payload(m))
    if msg.msgtype == fg.COMPRESSED_IMAGE:
        return ImageHeader(t, frame_id, str(fg.field(m, "format", "")), True), 0, False, pixels
    h, w = int(fg.field(m, "height", 0)), int(fg.field(m, "width", 0))
    step = int(fg.field(m, "step", 0))
    if not header_only and (len(pixels) < step * h or step < w):
        raise DecodeError(
            f"image on {msg.topic!r} is cut short: {len(pixels)} bytes for {h} rows of {step}"
        )
    hdr = ImageHeader(t, frame_id, str(fg.field(m, "encoding", "")), False, h, w)
    return hdr, step, False, pixels


def _image_file(msg: RawMessage) -> NativeImage | None:
    """The image file of a folder format's message; None for a message with a payload."""
    return msg.data if isinstance(msg.data, NativeImage) else None


def image_header(msg: RawMessage) -> ImageHeader:
    img = _image_file(msg)
    if img is not None:
        return ImageHeader(msg.log_time_ns, "", img.path.suffix.lstrip("."), True)
    return _parse_image(msg, header_only=True)[0]


def check_encoding(hdr: ImageHeader, kind: str, topic: str) -> None:
    """Fail early, before any pixel is read, on an encoding the pipeline cannot use."""
    if hdr.compressed:
        return
    allowed = {"color": COLOR_ENCODINGS, "semantic": LABEL_ENCODINGS}.get(kind, DEPTH_ENCODINGS)
    if hdr.encoding not in allowed:
        raise DecodeError(
            f"{kind} topic {topic!r} has image encoding {hdr.encoding!r}, which is not "
            f"supported for {kind}; supported: {', '.join(allowed)} (or a CompressedImage)"
        )


def _rows(
    pixels: memoryview, h: int, w: int, step: int, channels: int, dtype: str, big: bool
) -> NDArray[Any]:
    item = np.dtype(dtype).itemsize
    arr = np.frombuffer(pixels, dtype=np.uint8, count=step * h).reshape(h, step)
    arr = arr[:, : w * channels * item]
    out = np.ascontiguousarray(arr).view((">" if big else "<") + dtype[1:] if item > 1 else dtype)
    return out.reshape(h, w, channels) if channels > 1 else out.reshape(h, w)


def _imdecode(data: bytes | memoryview, flags: int, topic: str) -> NDArray[Any]:
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), flags)
    if img is None:
        raise DecodeError(f"compressed image on {topic!r} cannot be decoded")
    return img


def decode_color(msg: RawMessage) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 RGB."""
    file = _image_file(msg)
    if file is not None:
        bgr = cv2.imread(str(file.path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise DecodeError(f"image file {file.path} cannot be read")
        return np.ascontiguousarray(bgr[:, :, ::-1])
    hdr, step, big, px = _parse_image(msg)
    if hdr.compressed:
        return np.ascontiguousarray(_imdecode(px, cv2.IMREAD_COLOR, msg.topic)[:, :, ::-1])
    check_encoding(hdr, "color", msg.topic)
    enc, h, w = hdr.encoding, hdr.height, hdr.width
    if enc in ("mono8", "8UC1"):
        g = _rows(px, h, w, step, 1, "|u1", big)
        return np.repeat(g[:, :, None], 3, axis=2)
    ch = 4 if enc in ("rgba8", "bgra8") else 3
    img = _rows(px, h, w, step, ch, "|u1", big)[:, :, :3]
    if enc.startswith("bgr"):
        img = img[:, :, ::-1]
    return np.ascontiguousarray(img)


def decode_depth(msg: RawMessage, unit_m: float) -> NDArray[np.float32]:
    """(H, W) float32 depth in metres, 0 where invalid. `unit_m` scales 16-bit depth."""
    img = _image_file(msg)
    if img is not None:
        raw = cv2.imread(str(img.path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise DecodeError(f"depth file {img.path} cannot be read")
        if img.invalid_value is not None:
            raw = np.where(raw == img.invalid_value, 0, raw)
        return (raw.astype(np.float32) * np.float32(img.depth_unit_m)).astype(np.float32)
    hdr, step, big, px = _parse_image(msg)
    if hdr.compressed:
        data = bytes(px)
        start = data.find(b"\x89PNG")
        if start < 0:
            raise DecodeError(f"compressed depth on {msg.topic!r} holds no PNG ({hdr.encoding})")
        raw = _imdecode(data[start:], cv2.IMREAD_UNCHANGED, msg.topic)
        if raw.dtype != np.uint16:
            raise DecodeError(f"compressed depth on {msg.topic!r} is not 16-bit ({raw.dtype})")
        if hdr.encoding.strip().upper().startswith("32FC1"):
            # image_transport's compressedDepth of float depth: quantised inverse depth, with
            # depth = A / (v - B) from the 12-byte header {format, depthQuantA, depthQuantB}
            if start < 12:
                raise DecodeError(f"compressed 32FC1 depth on {msg.topic!r} lacks its header")
            quant_a, quant_b = struct.unpack_from("<ff", data, start - 8)
            v = raw.astype(np.float64)
            with np.errstate(divide="ignore", invalid="ignore"):
                d = np.where(v > 0, quant_a / (v - quant_b), 0.0)
            return np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32)
        return (raw.astype(np.float32) * np.float32(unit_m)).astype(np.float32)
    check_encoding(hdr, "depth", msg.topic)
    if hdr.encoding == "32FC1":
        d = _rows(px, hdr.height, hdr.width, step, 1, "<f4", big).astype(np.float32)
        return np.where(np.isfinite(d) & (d > 0), d, 0).astype(np.float32)
    raw = _rows(px, hdr.height, hdr.width, step, 1, "<u2", big)
    return (raw.astype(np.float32) * np.float32(unit_m)).astype(np.float32)


def decode_labels(msg: RawMessage) -> NDArray[np.uint8]:
    """(H, W) uint8 class ids from a mono8 semantic image."""
    file = _image_file(msg)
    if file is not None:
        lab = cv2.imread(str(file.path), cv2.IMREAD_UNCHANGED)
        if lab is None or lab.ndim != 2:
            raise DecodeError(f"semantic file {file.path} is not a single-channel image")
        return lab.astype(np.uint8)
    hdr, step, big, px = _parse_image(msg)
    if hdr.compressed:
        return _imdecode(px, cv2.IMREAD_UNCHANGED, msg.topic).astype(np.uint8)
    if hdr.encoding not in ("mono8", "8UC1"):
        raise DecodeError(
            f"semantic topic {msg.topic!r} has encoding {hdr.encoding!r}; it must be mono8"
        )
    return np.ascontiguousarray(_rows(px, hdr.height, hdr.width, step, 1, "|u1", big))
