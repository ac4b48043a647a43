"""MCAP channels in self-describing encodings: Foxglove schemas in protobuf or JSON.

Files written by the Foxglove SDK (or by any tool with `foxglove-schemas-protobuf`) carry
`foxglove.PoseInFrame`, `foxglove.FrameTransform`, `foxglove.RawImage`, ... as protobuf (the
schema is a FileDescriptorSet, decoded through mcap-protobuf-support) or as JSON (decoded as it
is). The reader hands each such message on as an `EncodedMessage`; `decode` turns it into
values. Protobuf messages and JSON objects are read through the same accessors (`field`,
`stamp_ns`, ...), so the two encodings share one code path.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from ..errors import DecodeError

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

    def decode(self, data: bytes | memoryview) -> Any:
        """A protobuf message object, or the JSON object as dicts and lists."""
        if self.message_encoding == "json":
            return json.loads(bytes(data))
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
    if isinstance(data, str):
        try:
            return base64.b64decode(data, validate=True)
        except ValueError as exc:
            raise DecodeError(f"image data is not valid base64: {exc}") from None
    return bytes(data)
