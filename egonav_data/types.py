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
    """Messages left out of a dataset, by reason. Every one is counted and reported.

    `short_stretch`: pose samples in a stretch between two gaps (pauses over `max_gap_s`) too
    short to hold a grid time, so no frame was made of them; `short_stretch_s`, in seconds, the
    pose time those stretches span (from the first to the last sample of each run of them).
    `keyframe_without_images`: keyframe candidates without images within tolerance, whose
    keyframe moved to the next frame with images (not messages)."""

    duplicate: int = 0
    out_of_order: int = 0
    invalid_pose: int = 0
    undecodable: int = 0
    short_stretch: int = 0
    short_stretch_s: float = 0.0
    keyframe_without_images: int = 0

    def total(self) -> int:
        """Messages dropped (keyframe candidates that had no images are not messages)."""
        return (
            self.duplicate
            + self.out_of_order
            + self.invalid_pose
            + self.undecodable
            + self.short_stretch
        )

    def as_dict(self) -> dict[str, int | float]:
        return {
            "duplicate": self.duplicate,
            "out_of_order": self.out_of_order,
            "invalid_pose": self.invalid_pose,
            "undecodable": self.undecodable,
            "short_stretch": self.short_stretch,
            "short_stretch_s": round(self.short_stretch_s, 3),
            "keyframe_without_images": self.keyframe_without_images,
        }

    def left_out(self) -> list[str]:
        """The messages left out, as phrases (`3 duplicate`, ...); empty when none were."""
        words = {
            "duplicate": "duplicate",
            "out_of_order": "out of order",
            "invalid_pose": "invalid pose",
            "undecodable": "undecodable",
        }
        out = [f"{getattr(self, k)} {w}" for k, w in words.items() if getattr(self, k)]
        if self.short_stretch:
            out.append(
                f"{self.short_stretch} pose sample(s) ({self.short_stretch_s:.1f} s) in "
                "stretches between gaps too short to make a frame"
            )
        return out


RecordingStatus = Literal["done", "skipped", "failed"]


@dataclass
class RecordingReport:
    """What ingest did with one recording (for a skipped one: what its marker records)."""

    source: str
    recording_id: str
    status: RecordingStatus
    reason: str = ""
    frames: int = 0
    keyframes: int = 0
    segments: int = 0
    gaps: int = 0
    """Pauses over `max_gap_s` between two segments of a track: segments = tracks + gaps."""
    tracks: int = 0
    """Tracks with frames: 1, or one a person in a multi-track file."""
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
            "tracks": self.tracks,
            "dropped": self.dropped.as_dict(),
            "warnings": list(self.warnings),
            "seconds": round(self.seconds, 3),
        }


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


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

    @staticmethod
    def _counts(reports: list[RecordingReport]) -> dict[str, int]:
        return {
            "frames": sum(r.frames for r in reports),
            "keyframes": sum(r.keyframes for r in reports),
            "segments": sum(r.segments for r in reports),
            "gaps": sum(r.gaps for r in reports),
            "tracks": sum(r.tracks for r in reports),
            "dropped": sum(r.dropped.total() for r in reports),
        }

    def totals(self) -> dict[str, int]:
        """Recordings by status; the counts of those done (written by this call), and as
        `skipped_<count>` those of the ones skipped (already in the dataset, not read again)."""
        skipped = self._counts(self.by_status("skipped"))
        return {
            "done": len(self.by_status("done")),
            "skipped": len(self.by_status("skipped")),
            "failed": len(self.by_status("failed")),
            **self._counts(self.by_status("done")),
            **{f"skipped_{k}": v for k, v in skipped.items()},
        }

    @staticmethod
    def _frames_line(c: dict[str, int]) -> str:
        split = f"{_plural(c['gaps'], 'gap')}: pauses over max_gap_s" if c["gaps"] else "no gaps"
        return (
            f"{_plural(c['frames'], 'frame')} in {_plural(c['segments'], 'segment')} "
            f"({_plural(c['tracks'], 'track')}, {split}), {_plural(c['keyframes'], 'keyframe')}"
        )

    def summary(self) -> str:
        """A few human-readable lines: recordings by status, what was written and what was
        already there, then per recording what was left out, warnings, and failures."""
        t = self.totals()
        lines = [
            f"recordings: {t['done']} done, {t['skipped']} skipped (already done), "
            f"{t['failed']} failed"
        ]
        done, skipped = self.by_status("done"), self.by_status("skipped")
        if done:
            lines.append(
                f"written: {self._frames_line(self._counts(done))}; "
                f"dropped messages: {t['dropped']}"
            )
        if skipped:
            lines.append(
                "already in the dataset (not read again): "
                + self._frames_line(self._counts(skipped))
            )
        if not done and not skipped:
            lines.append("written: nothing")
        for r in done:
            d = r.dropped.left_out()
            if r.unpaired_depth:
                d.append(f"{r.unpaired_depth} depth images without a colour image")
            if d:
                lines.append(f"  {r.recording_id}: left out: {', '.join(d)}")
            moved = r.dropped.keyframe_without_images
            if moved:
                lines.append(
                    f"  {r.recording_id}: {_plural(moved, 'keyframe')} moved to the next frame "
                    "with images (none within image_tolerance_s of the frame)"
                    if r.keyframes
                    else f"  {r.recording_id}: {_plural(moved, 'keyframe candidate')} without "
                    "images within image_tolerance_s, and no later frame with images to take it"
                )
            lines.extend(f"  {r.recording_id}: warning: {w}" for w in r.warnings)
        for r in skipped:  # e.g. a split changed in the marker alone
            lines.extend(f"  {r.recording_id}: {w}" for w in r.warnings)
        lines.extend(f"  FAILED {r.source}: {r.reason}" for r in self.by_status("failed"))
        return "\n".join(lines)
