"""Small frozen records passed between the stages of the data pipeline.

Units are in field names; arrays carry their shape, dtype and unit in the docstring.
"""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

MessageEncoding = Literal["cdr", "ros1", "native"]


@dataclass(frozen=True)
class TopicInfo:
    """One stream of a recording.

    `msgtype` is normalised to the ROS 2 spelling (`nav_msgs/msg/Odometry`) whatever the container;
    `count` is the number of messages where the container's index tells it, else None.
    """

    name: str
    msgtype: str
    encoding: MessageEncoding
    count: int | None = None


@dataclass(frozen=True, slots=True)
class RawMessage:
    """One serialized message as the container stores it.

    `data` is the payload (CDR or ROS 1 bytes, or a Python object for `native` folder formats);
    `locator` lets the recording fetch the same message again without reading the whole file.
    From `fetch`, `data` is None for a message that could not be read back (a damaged chunk).
    """

    topic: str
    msgtype: str
    log_time_ns: int
    data: Any
    encoding: MessageEncoding
    locator: Hashable


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels of an image `width` x `height`."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion: tuple[float, ...] = ()

    def matrix(self) -> NDArray[np.float64]:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class PoseTrack:
    """A pose stream, ordered in time.

    t_ns: (N,) int64 ns; position_m: (N, 3) float64 m; orientation_xyzw: (N, 4) float64 unit
    quaternions of T_W_B.
    """

    t_ns: NDArray[np.int64]
    position_m: NDArray[np.float64]
    orientation_xyzw: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


@dataclass(frozen=True)
class ImageStamp:
    """Where one image message lies, and when it was taken (t_ns, ns)."""

    t_ns: int
    locator: Hashable


@dataclass
class DropCounts:
    """Messages left out of a dataset, by reason. Every one is counted and reported."""

    duplicate: int = 0
    out_of_order: int = 0
    invalid_pose: int = 0
    undecodable: int = 0
    keyframe_without_images: int = 0

    def total(self) -> int:
        """Messages dropped (keyframe candidates that had no images are not messages)."""
        return self.duplicate + self.out_of_order + self.invalid_pose + self.undecodable

    def as_dict(self) -> dict[str, int]:
        return {
            "duplicate": self.duplicate,
            "out_of_order": self.out_of_order,
            "invalid_pose": self.invalid_pose,
            "undecodable": self.undecodable,
            "keyframe_without_images": self.keyframe_without_images,
        }


RecordingStatus = Literal["done", "skipped", "failed"]


@dataclass
class RecordingReport:
    """What ingest did with one recording."""

    source: str
    recording_id: str
    status: RecordingStatus
    reason: str = ""
    frames: int = 0
    keyframes: int = 0
    segments: int = 0
    gaps: int = 0
    dropped: DropCounts = field(default_factory=DropCounts)
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0
    split: str | None = None
    """The split its marker records (train, val, test or None)."""
    unpaired_depth: int = 0
    """Depth images with no colour image within `color_depth_tolerance_s` of their own stamp
    (never a keyframe's where there is a colour stream); not messages lost."""

    def as_dict(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "recording_id": self.recording_id,
            "status": self.status,
            "split": self.split,
            "unpaired_depth": self.unpaired_depth,
            "reason": self.reason,
            "frames": self.frames,
            "keyframes": self.keyframes,
            "segments": self.segments,
            "gaps": self.gaps,
            "dropped": self.dropped.as_dict(),
            "warnings": list(self.warnings),
            "seconds": round(self.seconds, 3),
        }


@dataclass
class IngestReport:
    """What one `ingest` call did, recording by recording."""

    dataset: str
    recordings: list[RecordingReport] = field(default_factory=list)

    def by_status(self, status: RecordingStatus) -> list[RecordingReport]:
        return [r for r in self.recordings if r.status == status]

    @property
    def ok(self) -> bool:
        return not self.by_status("failed")

    def totals(self) -> dict[str, int]:
        done = self.by_status("done")
        return {
            "done": len(done),
            "skipped": len(self.by_status("skipped")),
            "failed": len(self.by_status("failed")),
            "frames": sum(r.frames for r in done),
            "keyframes": sum(r.keyframes for r in done),
            "segments": sum(r.segments for r in done),
            "gaps": sum(r.gaps for r in done),
            "dropped": sum(r.dropped.total() for r in done),
        }

    def summary(self) -> str:
        """A few human-readable lines: totals, then one line per failed recording."""
        t = self.totals()
        lines = [
            f"recordings: {t['done']} done, {t['skipped']} skipped (already done), "
            f"{t['failed']} failed",
            f"frames: {t['frames']}  keyframes: {t['keyframes']}  segments: {t['segments']}  "
            f"gaps: {t['gaps']}  dropped messages: {t['dropped']}",
        ]
        for r in self.by_status("done"):
            d = [f"{v} {k.replace('_', ' ')}" for k, v in r.dropped.as_dict().items() if v]
            if r.unpaired_depth:
                d.append(f"{r.unpaired_depth} depth images without a colour image")
            if d:
                lines.append(f"  {r.recording_id}: left out: {', '.join(d)}")
            lines.extend(f"  {r.recording_id}: warning: {w}" for w in r.warnings)
        for r in self.by_status("skipped"):  # e.g. a split changed in the marker alone
            lines.extend(f"  {r.recording_id}: {w}" for w in r.warnings)
        lines.extend(f"  FAILED {r.source}: {r.reason}" for r in self.by_status("failed"))
        return "\n".join(lines)
