"""MCAP channels in self-describing encodings: Foxglove schemas in protobuf or JSON.

Files written by the Foxglove SDK (or by any tool with `foxglove-schemas-protobuf`) carry
`foxglove.PoseInFrame`, `foxglove.FrameTransform`, `foxglove.RawImage`, ... as protobuf (the
schema is a FileDescriptorSet, decoded through mcap-protobuf-support) or as JSON (decoded as it
is). ROS 2 carries the same schemas as the `foxglove_msgs` package (`foxglove_msgs/msg/
PoseInFrame`, ... in CDR, defined by a `ros2msg` or `ros2idl` schema or the bag's definitions):
the readers give those the Foxglove name and a CDR codec (`ros_schema`, `codec_for_ros`), so
they take the same roles. The reader hands each such message on as an `EncodedMessage`;
`decode` turns it into values. Protobuf messages, JSON objects and rosbags' dataclasses are
read through the same accessors (`field`, `stamp_ns`, ...), so the encodings share one path.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from ..errors import DecodeError
from .base import normalize_msgtype, ros_types

POSE_IN_FRAME = "foxglove.PoseInFrame"
ODOMETRY = "foxglove.Odometry"
FRAME_TRANSFORM = "foxglove.FrameTransform"
FRAME_TRANSFORMS = "foxglove.FrameTransforms"
RAW_IMAGE = "foxglove.RawImage"
COMPRESSED_IMAGE = "foxglove.CompressedImage"
CAMERA_CALIBRATION = "foxglove.CameraCalibration"
SCHEMAS = (
    POSE_IN_FRAME,
    ODOMETRY,
    FRAME_TRANSFORM,
    FRAME_TRANSFORMS,
    RAW_IMAGE,
    COMPRESSED_IMAGE,
    CAMERA_CALIBRATION,
)
"""The Foxglove schemas ingest gives a role (docs/ingest.md)."""

READABLE_ENCODINGS = ("protobuf", "json")
ROS_PACKAGE = "foxglove_msgs/msg/"
"""The ROS 2 package of the same schemas (CDR)."""


def ros_schema(msgtype: str) -> str | None:
    """The Foxglove schema of a ROS type that ingest reads as one (`foxglove_msgs/msg/
    PoseInFrame` -> `foxglove.PoseInFrame`), else None."""
    name = normalize_msgtype(msgtype)
    if not name.startswith(ROS_PACKAGE):
        return None
    schema = "foxglove." + name[len(ROS_PACKAGE) :]
    return schema if schema in SCHEMAS else None


class SchemaCodec:
    """Decodes the messages of one channel: protobuf by the schema's FileDescriptorSet (the
    classes are built once, on first use), JSON by `json.loads`."""

    def __init__(
        self, message_encoding: str, schema_name: str, schema_encoding: str, schema: bytes
    ) -> None:
        self.message_encoding = message_encoding
        self.schema_name = schema_name
        self._schema = Schema(id=0, data=schema, encoding=schema_encoding, name=schema_name)
        self._decoder: Callable[[bytes], Any] | None = None
        self.ros_type = ""
        """For CDR: the ROS type (`foxglove_msgs/msg/...`) that `schema` defines."""
        self._store: Any = None

    def _ros(self) -> Any:
        """A rosbags typestore that knows the ROS type (from the schema where it defines it:
        the standard stores lack foxglove_msgs)."""
        if self._store is None:
            from rosbags.typesys import Stores, get_typestore

            store = get_typestore(Stores.LATEST)
            text = self._schema.data.decode("utf-8", "replace")
            if text.strip():
                try:
                    store.register(ros_types(text, self.ros_type))
                except Exception as exc:
                    raise DecodeError(
                        f"the definition of {self.ros_type} cannot be parsed: {exc}"
                    ) from None
            if self.ros_type not in store.types:
                raise DecodeError(
                    f"{self.ros_type} is not defined by the recording (no message definition "
                    "or schema for it)"
                )
            self._store = store
        return self._store

    def decode(self, data: bytes | memoryview) -> Any:
        """A protobuf message object, or the JSON object as dicts and lists."""
        if self.message_encoding == "json":
            return json.loads(bytes(data))
        if self.message_encoding == "cdr":
            return self._ros().deserialize_cdr(bytes(data), self.ros_type)
        if self._decoder is None:
            decoder = DecoderFactory().decoder_for("protobuf", self._schema)
            if decoder is None:
                raise DecodeError(
                    f"schema {self.schema_name!r} is not a protobuf FileDescriptorSet"
                )
            self._decoder = decoder
        return self._decoder(bytes(data))


def codec_for(
    message_encoding: str, schema_name: str, schema_encoding: str, schema: bytes
) -> SchemaCodec | None:
    """A codec for a channel's encoding, or None where we cannot read it (flatbuffer, cbor,
    protobuf without its FileDescriptorSet, ...)."""
    if message_encoding == "json":
        return SchemaCodec("json", schema_name, schema_encoding, schema)
    if message_encoding == "protobuf" and schema_encoding == "protobuf" and schema:
        return SchemaCodec("protobuf", schema_name, schema_encoding, schema)
    return None


def codec_for_ros(ros_type: str, definition: str) -> SchemaCodec:
    """A codec for CDR messages of a `foxglove_msgs` type, by its definition (`msg` text or
    IDL; may be empty where the type is otherwise known)."""
    schema = ros_schema(ros_type)
    codec = SchemaCodec("cdr", schema or ros_type, "ros2", definition.encode())
    codec.ros_type = normalize_msgtype(ros_type)
    return codec


@dataclass(frozen=True, slots=True)
class EncodedMessage:
    """A protobuf or JSON payload as the file stores it, with the codec that reads it."""

    data: bytes | memoryview
    codec: SchemaCodec

    def decode(self) -> Any:
        try:
            return self.codec.decode(self.data)
        except DecodeError:
            raise
        except Exception as exc:
            raise DecodeError(
                f"cannot decode a {self.codec.schema_name} ({self.codec.message_encoding}): {exc}"
            ) from exc

    def __len__(self) -> int:
        return len(self.data)


def field(m: Any, name: str, default: Any = None) -> Any:
    """A field of a protobuf message or a JSON object (absent JSON fields give `default`)."""
    if isinstance(m, dict):
        return m.get(name, default)
    return getattr(m, name, default)


def stamp_ns(m: Any) -> int:
    """The message's `timestamp` in ns: protobuf's Timestamp (seconds, nanos) or JSON's
    {sec, nsec}; 0 where it has none."""
    ts = field(m, "timestamp")
    if ts is None:
        return 0
    if isinstance(ts, dict):
        return int(ts.get("sec", 0)) * 1_000_000_000 + int(ts.get("nsec", 0))
    if hasattr(ts, "nanosec"):  # ROS 2's builtin_interfaces/Time
        return int(ts.sec) * 1_000_000_000 + int(ts.nanosec)
    return int(ts.seconds) * 1_000_000_000 + int(ts.nanos)


def vector3(v: Any) -> tuple[float, float, float]:
    return (float(field(v, "x", 0.0)), float(field(v, "y", 0.0)), float(field(v, "z", 0.0)))


def quaternion(q: Any) -> tuple[float, float, float, float]:
    return (
        float(field(q, "x", 0.0)),
        float(field(q, "y", 0.0)),
        float(field(q, "z", 0.0)),
        float(field(q, "w", 0.0)),
    )


def payload(m: Any) -> bytes:
    """The `data` bytes of an image message (base64 in JSON)."""
    data = field(m, "data", b"")
    if isinstance(data, np.ndarray):  # ROS 2's uint8[]
        return data.tobytes()
    if isinstance(data, str):
        try:
            return base64.b64decode(data, validate=True)
        except ValueError as exc:
            raise DecodeError(f"image data is not valid base64: {exc}") from None
    return bytes(data)
