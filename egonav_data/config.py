"""Ingest configuration: a frozen dataclass, validated on construction, loadable from TOML.

The config that made a recording is saved with it (`meta/recordings/<id>.json`) and its hash
decides whether a re-run may skip that recording.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ConfigError

ROLES = ("pose", "color", "depth", "color_info", "depth_info", "semantic", "joints")
WORLD_UP_AXES = ("+x", "-x", "+y", "-y", "+z", "-z")
FLOOR_UP = "floor"
"""world_up that levels the world by the floor in the depth images (docs/ingest.md)."""
TIME_SOURCES = ("header", "log")
WORLD_UP_CHECKS = ("error", "warn")
SPLITS = ("train", "val", "test")


def check_split(split: str | None) -> str | None:
    """A split name as a recording's marker holds it: `train`, `val`, `test`, or None (`none`
    or an empty string clear it). Anything else is a ConfigError that lists the names."""
    if split is None:
        return None
    name = str(split).strip().lower()
    if name in ("", "none", "null"):
        return None
    if name not in SPLITS:
        raise ConfigError(
            f"unknown split {split!r}; a split is one of {', '.join(SPLITS)} (or none to clear it)"
        )
    return name


@dataclass(frozen=True)
class IngestConfig:
    """Everything that decides what ingest writes, and how it checks what it reads. The
    defaults are the reference pipeline's (docs/ingest.md)."""

    fps: float = 20.0
    """State grid rate, Hz."""
    max_gap_s: float = 0.25
    """A pause in the pose stream longer than this ends a segment (never interpolated across)."""
    keyframe_angle_deg: float = 15.0
    keyframe_distance_m: float = 1.0
    image_tolerance_s: float = 0.05
    """A keyframe takes the (paired) depth image nearest its time, if within this."""
    color_depth_tolerance_s: float = 0.02
    """A depth image is paired with the colour image nearest its own stamp, if within this;
    a depth image without one is never a keyframe's (counted as `depth_without_color`)."""
    reorder_window_s: float = 0.5
    """Messages up to this far behind the newest are put back in order; older ones are dropped."""
    time_source: str = "header"
    """`header`: header.stamp where the message has one (log time otherwise); `log`: log time."""
    world_up: str = "+z"
    """The axis of the pose source's world frame that points up (against gravity)."""
    world_up_check: str = "error"
    """Where the floor in the keyframes' depth images says that another axis than `world_up`
    points up (by more than 30 degrees): `error`, the recording fails with the axis to pass
    and the batch goes on; `warn`, it is ingested as it is, with a warning. An up that only
    the poses suggest is a warning either way (weaker evidence). A check only: no part of the
    config hash."""
    topics: Mapping[str, str] = field(default_factory=dict)
    """Role -> topic, overriding the roles found by message type and topic name."""
    pose_frame: str = ""
    """For tf poses: the child frame that is the wearer's body (default: the leaf of the tree)."""
    world_frame: str = ""
    """For tf poses: the fixed frame (default: the root of the tree)."""
    camera_extrinsic: tuple[float, ...] | None = None
    """T_B_C as x y z qx qy qz qw (m, unit quaternion); when set it is used instead of any tf
    that gives the camera (a measured calibration overrides the recording's)."""
    intrinsics: tuple[float, ...] | None = None
    """fx fy cx cy in pixels, used when the recording has no camera_info."""
    depth_unit_m: float | None = None
    """Metres per unit of 16-bit depth; default from the recording (rs-record) or 0.001."""
    depth_max_m: float = 10.0
    canny_low: int = 25
    canny_high: int = 32
    canny_dilate_px: int = 10
    canny_width: int = 0
    """0: Canny and the dilation at the depth image's own width (the reference pipeline). A
    width above the image's: the 8-bit depth scaled up (linear) to that many pixels across
    for Canny and the dilation, the edge mask scaled back (a pixel is cut where any part of
    it is an edge). The thresholds are per pixel, so this cleans a low-resolution image as
    the reference cleans one that wide (848: the D455's native width)."""
    jpeg_quality: int = 95
    pose_only: bool = False
    """Ingest the trajectory alone (no keyframes) when the recording has no images."""
    static_pose: bool = False
    """The recording has images but no pose: treat the camera as still at the origin."""
    tum_camera_poses: bool = True
    """A TUM trajectory file (`t tx ty tz qx qy qz qw`) holds camera poses in the optical
    frame, as the TUM RGB-D benchmark's ground truth does: turned into the body's. False: the
    file holds body poses (x forward, z up), read as they are (evo and SLAM tools write
    either)."""
    verify_checksums: bool = False
    """Decompress every MCAP chunk in full and check its CRC on the first pass (slower: by
    default image payloads past their header are not decompressed, and only the chunks of
    keyframe images are checked). A check only: no part of the config hash."""

    def __post_init__(self) -> None:
        def positive(name: str) -> None:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a positive number, got {value!r}")

        for name in (
            "fps",
            "max_gap_s",
            "keyframe_angle_deg",
            "keyframe_distance_m",
            "image_tolerance_s",
            "color_depth_tolerance_s",
            "reorder_window_s",
            "depth_max_m",
        ):
            positive(name)
        if self.max_gap_s < 1.0 / self.fps:
            raise ConfigError(
                f"max_gap_s={self.max_gap_s} is shorter than one grid step (1/fps = "
                f"{1.0 / self.fps:.3f} s); raise max_gap_s or fps"
            )
        if self.world_up_check not in WORLD_UP_CHECKS:
            raise ConfigError(
                f"world_up_check must be one of {', '.join(WORLD_UP_CHECKS)}, got "
                f"{self.world_up_check!r}"
            )
        if self.time_source not in TIME_SOURCES:
            raise ConfigError(
                f"time_source must be one of {TIME_SOURCES}, got {self.time_source!r}"
            )
        up = self.world_up.strip().lower()
        if up in ("x", "y", "z"):
            up = "+" + up
        if up not in (*WORLD_UP_AXES, FLOOR_UP):
            raise ConfigError(
                f"world_up must be one of {', '.join(WORLD_UP_AXES)} or {FLOOR_UP} (level the "
                f"world by the floor in the depth images), got {self.world_up!r}"
            )
        object.__setattr__(self, "world_up", up)
        unknown = sorted(set(self.topics) - set(ROLES))
        if unknown:
            raise ConfigError(
                f"unknown role(s) {unknown} in topics; the roles are {', '.join(ROLES)}"
            )
        object.__setattr__(self, "topics", dict(sorted(self.topics.items())))
        if self.camera_extrinsic is not None:
            ext = tuple(float(v) for v in self.camera_extrinsic)
            norm = math.sqrt(sum(v * v for v in ext[3:])) if len(ext) == 7 else 0.0
            if len(ext) != 7 or not all(math.isfinite(v) for v in ext) or abs(norm - 1) > 1e-3:
                raise ConfigError(
                    "camera_extrinsic must be 7 finite numbers x y z qx qy qz qw with a unit "
                    f"quaternion, got {self.camera_extrinsic!r}"
                )
            object.__setattr__(self, "camera_extrinsic", ext)
        if self.intrinsics is not None:
            intr = tuple(float(v) for v in self.intrinsics)
            if len(intr) != 4 or not all(math.isfinite(v) and v > 0 for v in intr):
                raise ConfigError(
                    f"intrinsics must be 4 positive numbers fx fy cx cy, got {self.intrinsics!r}"
                )
            object.__setattr__(self, "intrinsics", intr)
        if self.depth_unit_m is not None:
            positive("depth_unit_m")
        if not (0 <= self.canny_low <= self.canny_high <= 255):
            raise ConfigError(
                f"need 0 <= canny_low <= canny_high <= 255, got {self.canny_low}, {self.canny_high}"
            )
        if not (0 <= self.canny_dilate_px <= 100):
            raise ConfigError(f"canny_dilate_px must be in 0..100, got {self.canny_dilate_px}")
        if not isinstance(self.canny_width, int) or not (
            self.canny_width == 0 or 16 <= self.canny_width <= 8192
        ):
            raise ConfigError(
                f"canny_width must be 0 (the image's own width) or 16..8192 pixels, got "
                f"{self.canny_width!r}"
            )
        if not (1 <= self.jpeg_quality <= 100):
            raise ConfigError(f"jpeg_quality must be in 1..100, got {self.jpeg_quality}")
        for name in ("pose_only", "static_pose", "tum_camera_poses", "verify_checksums"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if self.pose_only and self.static_pose:
            raise ConfigError("pose_only and static_pose exclude each other; choose one")

    @property
    def grid_step_ns(self) -> int:
        return round(1e9 / self.fps)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["topics"] = dict(self.topics)
        for key in ("camera_extrinsic", "intrinsics"):
            if d[key] is not None:
                d[key] = list(d[key])
        return d

    def hash(self) -> str:
        """A stable hash (16 hex digits) of every setting that decides what is written: the
        checks of `CHECKS_ONLY` are hashed at their defaults, so that a re-run with them
        skips the recordings already done and hashes stay those of earlier versions."""
        settings = {**self.to_dict(), **_CHECK_DEFAULTS}
        for key, default in _LATER_DEFAULTS.items():  # added since: at their default, unhashed
            if settings.get(key) == default:
                del settings[key]
        blob = json.dumps(settings, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def replace(self, **changes: Any) -> IngestConfig:
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> IngestConfig:
        valid = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - valid)
        if unknown:
            raise ConfigError(
                f"unknown config key(s) {unknown}; valid keys are {', '.join(sorted(valid))}"
            )
        try:
            return cls(**dict(data))
        except TypeError as exc:
            raise ConfigError(f"bad config value: {exc}") from exc

    @classmethod
    def from_toml(cls, path: str | Path) -> IngestConfig:
        """Read `[ingest]` (or the top level) of a TOML file; `[ingest.topics]` maps roles."""
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text())
        except FileNotFoundError:
            raise ConfigError(f"config file {str(p)!r} does not exist") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config file {str(p)!r} is not valid TOML: {exc}") from None
        section = data.get("ingest", data)
        if not isinstance(section, dict):
            raise ConfigError(f"[ingest] in {str(p)!r} must be a table")
        return cls.from_dict(section)


CHECKS_ONLY = ("verify_checksums", "world_up_check")
"""Settings that only check what is read: they change no byte of what ingest writes."""
_LATER_DEFAULTS = {"tum_camera_poses": True, "canny_width": 0, "world_up_check": "error"}
"""Settings added after datasets were made: left out of the hash at their default, so that
those datasets' recordings keep their hashes (and are not ingested again)."""
_CHECK_DEFAULTS = {
    f.name: f.default for f in dataclasses.fields(IngestConfig) if f.name in CHECKS_ONLY
}
