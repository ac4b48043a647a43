"""Ingest: recordings into a dataset (frames + keyframes). The one module that composes stages.

Per recording, two passes. The first streams every message of the roles' topics: poses, tf,
camera models, and of each image only its header (when, which frame). From the poses come the
20 Hz frames and the keyframes; the second pass fetches just the keyframes' images, which are
decoded, registered, cleaned and encoded one at a time. Memory stays bounded by a few images.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import re
import shutil
import time
import traceback
from array import array
from collections import defaultdict
from collections.abc import Callable, Hashable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from .._version import __version__
from ..config import FLOOR_UP, SPLITS, IngestConfig, check_split
from ..errors import ConfigError, DecodeError, EgonavDataError, RecordingError, RoleError
from ..geometry import matrix, world_up_rotation
from ..recording import (
    Recording,
    TumTrajectoryRecording,
    discover_sources,
    open_recording,
    sha256_of,
)
from ..recording.decode import (
    Deserializer,
    PoseSample,
    check_encoding,
    decode_camera_info,
    decode_color,
    decode_depth,
    decode_float,
    decode_labels,
    decode_pose,
    decode_transforms,
    image_header,
    message_time,
)
from ..recording.native import optical_extrinsic
from ..recording.roles import Roles, config_for, recording_roles, require_roles
from ..recording.tf import TfTree
from ..stages.depth import clean_depth, encode_depth_png, register_depth
from ..stages.keyframes import latest_keyframe_index, select_keyframes
from ..stages.sanity import (
    AXES,
    UpEstimate,
    check_walk,
    check_world_up,
    estimate_up,
    floor_normal,
    up_from_floors,
)
from ..stages.sync import (
    Grid,
    clean_track,
    empty_grid,
    interpolate_pose,
    segment_around,
    span_ids,
    to_grid,
)
from ..store import (
    FRAMES_SCHEMA,
    KEYFRAMES_SCHEMA,
    Dataset,
    atomic_path,
    parquet_options,
    typed_safe_id,
    write_json_atomic,
)
from ..types import (
    CameraIntrinsics,
    DropCounts,
    ImageStamp,
    IngestReport,
    PoseTrack,
    RawMessage,
    RecordingReport,
)
from .parallel import map_in_processes

ProgressFn = Callable[[int], None]
KEYFRAME_BATCH = 8


# --------------------------------------------------------------------------- pass 1
class _PoseColumns:
    """Pose samples as flat typed arrays, with their log times: 72 bytes a sample, an hour at
    200 Hz in 52 MB."""

    def __init__(self) -> None:
        self.t = array("q")
        self.log = array("q")
        self.values = array("d")
        self.child_frame_id = ""

    def add(self, p: PoseSample, log_ns: int) -> None:
        self.t.append(p.t_ns)
        self.log.append(log_ns)
        self.values.extend(p.position_m)
        self.values.extend(p.orientation_xyzw)
        if not self.child_frame_id and p.child_frame_id:
            self.child_frame_id = p.child_frame_id

    def arrays(self) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
        v = np.frombuffer(self.values, dtype=np.float64).reshape(-1, 7)
        return np.frombuffer(self.t, dtype=np.int64).copy(), v[:, :3].copy(), v[:, 3:].copy()

    def log_times(self) -> NDArray[np.int64]:
        return np.frombuffer(self.log, dtype=np.int64).copy()


@dataclass
class _Scan:
    """What the first pass learns."""

    poses: dict[str, _PoseColumns] = field(default_factory=lambda: defaultdict(_PoseColumns))
    tf: TfTree = field(default_factory=TfTree)
    stamps: dict[str, list[ImageStamp]] = field(default_factory=lambda: defaultdict(list))
    frame_ids: dict[str, str] = field(default_factory=dict)
    sizes: dict[str, tuple[int, int]] = field(default_factory=dict)
    """Role -> (width, height) of its first image (0, 0 for compressed images)."""
    intrinsics: dict[str, CameraIntrinsics] = field(default_factory=dict)
    stream_tf: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    depth_unit_m: float | None = None
    joints: dict[str, tuple[list[int], list[float]]] = field(default_factory=dict)
    """Joint name -> (times ns, positions rad): publishers may each send some joints."""
    joint_names: list[str] = field(default_factory=list)
    messages: int = 0


def _scan(
    rec: Recording, roles: Roles, cfg: IngestConfig, drops: DropCounts, progress: ProgressFn | None
) -> _Scan:
    s = _Scan()
    de = Deserializer(rec.definitions())
    image_roles = {
        t: r
        for r, t in (("color", roles.color), ("depth", roles.depth), ("semantic", roles.semantic))
        if t
    }
    info_roles = {t: r for r, t in (("color", roles.color_info), ("depth", roles.depth_info)) if t}
    pose_topics = set(roles.pose_tracks) if not roles.pose_from_tf else set()
    stream_tf_topics = {v: k for k, v in roles.stream_tf.items()}
    undecodable: dict[str, str] = {}
    tick = 0
    peek = () if cfg.verify_checksums else set(image_roles)
    for msg in rec.messages(roles.topics(), peek=peek):
        s.messages += 1
        tick += 1
        if progress is not None and tick >= 500:
            progress(tick)
            tick = 0
        topic = msg.topic
        try:
            if topic in image_roles:
                hdr = image_header(msg)
                role = image_roles[topic]
                if topic not in s.frame_ids:
                    check_encoding(hdr, role, topic)
                    s.frame_ids[topic] = hdr.frame_id
                    s.sizes[role] = (hdr.width, hdr.height)
                t = message_time(msg, hdr.t_ns, cfg.time_source)
                s.stamps[role].append(ImageStamp(t, msg.locator))
            elif topic in pose_topics:
                s.poses[topic].add(decode_pose(de, msg, cfg.time_source), msg.log_time_ns)
            elif (
                topic == roles.tf
                or topic == roles.tf_static
                or (roles.pose_from_tf and topic in roles.pose_tracks)
            ):
                static = topic == roles.tf_static
                for sample in decode_transforms(de, msg, cfg.time_source):
                    if not s.tf.add(sample, static):
                        drops.invalid_pose += 1
            elif topic in info_roles:
                if info_roles[topic] not in s.intrinsics:
                    s.intrinsics[info_roles[topic]] = decode_camera_info(de, msg)
            elif topic in stream_tf_topics:
                (sample,) = decode_transforms(de, msg, cfg.time_source)
                s.stream_tf[stream_tf_topics[topic]] = matrix(
                    np.array(sample.position_m), np.array(sample.orientation_xyzw)
                )
            elif topic == roles.depth_units:
                s.depth_unit_m = decode_float(de, msg)
            elif topic == roles.joints:
                m = de(msg)
                t_j = message_time(msg, _header_ns(m), cfg.time_source)
                for name, q in zip(m.name, m.position, strict=False):
                    if str(name) not in s.joints:
                        s.joints[str(name)] = ([], [])
                        s.joint_names.append(str(name))
                    series = s.joints[str(name)]
                    series[0].append(t_j)
                    series[1].append(float(q))
        except DecodeError as exc:
            if topic in image_roles and topic not in s.frame_ids:
                raise  # an unsupported encoding fails the recording before any work
            drops.undecodable += 1
            undecodable.setdefault(topic, str(exc))
    if progress is not None and tick:
        progress(tick)
    for topic, why in undecodable.items():
        rec.warn(f"{topic}: some messages could not be decoded ({why})")
    return s


def _header_ns(m: Any) -> int | None:
    h = getattr(m, "header", None)
    return int(h.stamp.sec) * 1_000_000_000 + int(h.stamp.nanosec) if h is not None else None


# --------------------------------------------------------------------------- poses
def _tracks(
    s: _Scan, roles: Roles, cfg: IngestConfig, drops: DropCounts, rec: Recording
) -> tuple[list[PoseTrack], str, UpEstimate | None]:
    """Clean pose tracks in the Z-up world, the body frame's name (for the extrinsic), and
    up in the source world as the poses suggest it (None for --static-pose)."""
    path = str(rec.path)
    window = round(cfg.reorder_window_s * 1e9)
    raw: list[tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]] = []
    logs: list[NDArray[np.int64] | None] = []  # each track's log times, where it has them
    body = cfg.pose_frame
    if cfg.static_pose:
        t_all = [st.t_ns for lst in s.stamps.values() for st in lst]
        if not t_all:
            raise RoleError(f"{path}: --static-pose needs images to set the time span; none found")
        t = np.arange(min(t_all), max(t_all) + cfg.grid_step_ns, cfg.grid_step_ns, dtype=np.int64)
        raw.append((t, np.zeros((t.size, 3)), np.tile([0.0, 0.0, 0.0, 1.0], (t.size, 1))))
        logs.append(None)
        unused = _unused_poses(s, roles)
        if unused:
            rec.warn(
                "--static-pose holds the camera still at the origin, but the recording has "
                f"poses: {unused} went unused; leave out --static-pose to follow them"
            )
    elif roles.pose_from_tf:
        world = cfg.world_frame or _single(s.tf.roots(), "world_frame", "root", s.tf)
        body = cfg.pose_frame or _single(s.tf.leaves(), "pose_frame", "leaf", s.tf)
        tr = s.tf.track(world, body)
        for note in s.tf.warnings:
            rec.warn(note)
        raw.append((tr.t_ns, tr.position_m, tr.orientation_xyzw))
        logs.append(None)
    else:
        for topic in roles.pose_tracks:
            cols = s.poses.get(topic, _PoseColumns())
            body = body or cols.child_frame_id
            raw.append(cols.arrays())
            logs.append(cols.log_times())
    cleaned = [
        clean_track(t, pos, quat, window, drops, log)
        for (t, pos, quat), log in zip(raw, logs, strict=True)
    ]
    if sum(len(t) for t in cleaned) == 0:
        raise RecordingError(
            f"{path}: the pose topic(s) {', '.join(roles.pose_tracks)} hold no valid pose "
            f"({drops.invalid_pose} invalid, {drops.out_of_order} out of order)"
        )
    pose_up = None if cfg.static_pose else _up_estimate(cleaned)
    if cfg.world_up == FLOOR_UP:  # levelled once the depth images are read (_level_by_floor)
        return cleaned, body.lstrip("/"), pose_up
    return _rotated(cleaned, world_up_rotation(cfg.world_up)), body.lstrip("/"), pose_up


def _rotated(tracks: list[PoseTrack], r_up: NDArray[np.float64]) -> list[PoseTrack]:
    """The tracks in the world that `r_up` (3, 3) takes the source's to."""
    up = Rotation.from_matrix(r_up)
    return [
        PoseTrack(
            tr.t_ns,
            tr.position_m @ r_up.T,
            (up * Rotation.from_quat(tr.orientation_xyzw)).as_quat(),
        )
        if len(tr)
        else tr
        for tr in tracks
    ]


def _to_z(up: NDArray[np.float64]) -> NDArray[np.float64]:
    """The least rotation (3, 3) that takes the unit vector `up` to +Z."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(up, z)
    s, c = float(np.linalg.norm(axis)), float(up @ z)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    return Rotation.from_rotvec(axis / s * math.atan2(s, c)).as_matrix()


def _pose_at(
    tracks: list[PoseTrack], t_ns: int, gap_ns: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """T_W_B at t_ns from the track and gap-free stretch that hold it; None outside them."""
    for tr in tracks:
        if len(tr) and tr.t_ns[0] <= t_ns <= tr.t_ns[-1]:
            seg = segment_around(tr, t_ns, gap_ns)
            if seg.t_ns[0] <= t_ns <= seg.t_ns[-1]:
                return interpolate_pose(seg, t_ns)
    return None


def _level_by_floor(
    rec: Recording,
    cfg: IngestConfig,
    cams: _Cameras | None,
    stamps: dict[str, list[ImageStamp]],
    tracks: list[PoseTrack],
    path: str,
) -> tuple[list[PoseTrack], dict[str, Any]]:
    """world_up floor: the tracks turned by the least rotation that takes up, as the floor
    in FLOOR_SAMPLES depth images spread over the recording (paired with colour or not)
    shows it (`floor_normal`,
    `up_from_floors`), to +Z; and what was found, for the recording's json."""
    if cams is None:
        why = "it is ingested pose only" if cfg.pose_only else "it has no depth topic"
        raise RecordingError(
            f"{path}: world_up {FLOOR_UP} levels the world by the floor in the depth images, "
            f"and {why}; give the source's up axis instead (--world-up +z, -y, ...)"
        )
    depth_imgs = stamps.get("depth", [])  # every depth image: the floor needs no colour
    picks = np.unique(np.linspace(0, len(depth_imgs) - 1, FLOOR_SAMPLES).round().astype(int))
    wanted = (
        {depth_imgs[int(i)].locator: depth_imgs[int(i)].t_ns for i in picks}
        if len(depth_imgs)
        else {}
    )
    gap = _gap_ns(cfg, rec)
    normals: list[NDArray[np.float64]] = []
    looked = 0
    for msg in rec.fetch(wanted):
        pose = _pose_at(tracks, wanted[msg.locator], gap) if msg.data is not None else None
        if pose is None:
            continue
        looked += 1
        t_wc = matrix(*pose) @ cams.t_body_camera
        n = floor_normal(_depth_image(msg, cfg, cams), cams.camera, t_wc)
        if n is not None:
            normals.append(n)
    est = up_from_floors(normals, looked, "depth images")
    if est is None:
        raise RecordingError(
            f"{path}: world_up {FLOOR_UP}: the floor shows in {len(normals)} of {looked} "
            "depth images looked at, too few to level the world by (at least 3, and a third of "
            "them, must agree within 15 degrees); give the source's up axis instead "
            "(--world-up +z, -y, ...)"
        )
    axis = min(AXES, key=lambda a: float(-(AXES[a] @ est.up)))
    off = math.degrees(math.acos(float(np.clip(AXES[axis] @ est.up, -1.0, 1.0))))
    if off > 5.0:
        rec.warn(
            f"world levelled by the floor: the source's up is "
            f"({', '.join(f'{v:+.3f}' for v in est.up)}), {off:.1f} degrees from its "
            f"{axis} axis ({est.how})"
        )
    r_up = _to_z(est.up)
    return _rotated(tracks, r_up), {
        "up_in_source": [round(float(v), 6) for v in est.up],
        "nearest_axis": axis,
        "degrees_from_axis": round(off, 3),
        "from": est.how,
        "rotation": [[round(float(v), 9) for v in row] for row in r_up],
    }


UP_SAMPLES = 100_000
"""At most this many poses (evenly spaced) go into the up estimate."""


def _up_estimate(tracks: list[PoseTrack]) -> UpEstimate | None:
    """Up in the source world from every track's poses together (every person of a track
    file walks on the same ground)."""
    pos = np.concatenate([t.position_m for t in tracks])
    quat = np.concatenate([t.orientation_xyzw for t in tracks])
    every = max(1, pos.shape[0] // UP_SAMPLES)
    return estimate_up(pos[::every], quat[::every])


def _unused_poses(s: _Scan, roles: Roles) -> str:
    """The pose streams a --static-pose ingest leaves unused, with their message counts."""
    if roles.pose_from_tf:
        moving = {edge: len(v) for edge, v in s.tf.dynamic.items() if len(v) > 1}
        if not moving:
            return ""
        edges = ", ".join(f"{p} -> {c}" for p, c in list(moving)[:3])
        return f"{roles.tf} ({sum(moving.values())} transforms of {edges})"
    told = [
        f"{t} ({len(s.poses[t].t)} messages)"
        for t in roles.pose_tracks
        if t in s.poses and len(s.poses[t].t)
    ]
    return ", ".join(told[:3]) + (f" and {len(told) - 3} more" if len(told) > 3 else "")


def _single(names: list[str], key: str, what: str, tf: TfTree) -> str:
    if len(names) == 1:
        return names[0]
    flag = "--pose-frame FRAME" if key == "pose_frame" else f"--set {key}=FRAME"
    raise RoleError(
        f"the tf tree has {len(names)} {what} frames ({', '.join(names) or 'none'}); name one "
        f"with {flag} ({key} in a config). Frames: {', '.join(sorted(tf.frames()))}"
    )


def _gap_ns(cfg: IngestConfig, rec: Recording) -> int:
    """The pause that ends a segment: max_gap_s, or 1.5 sample periods of a slow source."""
    gap_s = cfg.max_gap_s
    period = rec.extras().pose_period_s
    if period is not None:
        gap_s = max(gap_s, 1.5 * period)
    return round(gap_s * 1e9)


def _at_sample_rate(cfg: IngestConfig, rec: Recording) -> bool:
    """Whether the grid is the source's own sample rate (ETH/UCY tracks at fps 2.5): then
    every frame is a sample, nothing is interpolated (`_exact_grid`)."""
    period = rec.extras().pose_period_s
    return period is not None and round(period * 1e9) == cfg.grid_step_ns


def _exact_grid(g: Grid, tr: PoseTrack, cfg: IngestConfig, path: str) -> Grid:
    """A track's grid at its own sample rate: checked to hold every sample and nothing else
    (the positions are then the samples' own), with the velocities of backward differences
    (p_i - p_{i-1}) / dt, so that no frame's value depends on a later sample; the first frame
    of a segment, which has no past, gets zero velocities."""
    between = ~np.isin(tr.t_ns, g.t_ns)
    if between.any() or not np.isin(g.t_ns, tr.t_ns).all():
        first = int(tr.t_ns[np.argmax(between)]) if between.any() else 0
        raise RecordingError(
            f"{path}: at fps {cfg.fps:g}, the source's own sample rate, every frame must be a "
            f"sample, but {int(between.sum())} sample(s) (the first at {first / 1e9:.3f} s) lie "
            f"between the grid's times (multiples of {cfg.grid_step_ns / 1e9:g} s); ingest at "
            "another fps (interpolated) or put the samples on the grid"
        )
    dt = cfg.grid_step_ns * 1e-9
    follows = np.r_[False, g.segment_id[1:] == g.segment_id[:-1]]  # has a frame before it
    vel = np.zeros_like(g.velocity_mps)
    vel[1:] = np.diff(g.position_m, axis=0) / dt
    ang = np.zeros_like(g.angular_velocity_radps)
    if len(g) > 1:
        rot = Rotation.from_quat(g.orientation_xyzw)
        ang[1:] = (rot[1:] * rot[:-1].inv()).as_rotvec() / dt
    vel[~follows], ang[~follows] = 0.0, 0.0
    return dataclasses.replace(g, velocity_mps=vel, angular_velocity_radps=ang)


def _grid(
    tracks: list[PoseTrack], cfg: IngestConfig, rec: Recording
) -> tuple[Grid, NDArray[np.int32]]:
    grids, track_ids, seg = [], [], 0
    exact = _at_sample_rate(cfg, rec)
    for i, tr in enumerate(tracks):
        g = to_grid(tr, cfg.grid_step_ns, _gap_ns(cfg, rec), first_segment=seg)
        if exact:
            g = _exact_grid(g, tr, cfg, str(rec.path))
        seg += g.segments
        grids.append(g)
        track_ids.append(np.full(len(g), i, np.int32))
    if not grids:
        return empty_grid(), np.zeros(0, np.int32)
    cat = Grid(
        t_ns=np.concatenate([g.t_ns for g in grids]),
        segment_id=np.concatenate([g.segment_id for g in grids]),
        position_m=np.concatenate([g.position_m for g in grids]),
        orientation_xyzw=np.concatenate([g.orientation_xyzw for g in grids]),
        velocity_mps=np.concatenate([g.velocity_mps for g in grids]),
        angular_velocity_radps=np.concatenate([g.angular_velocity_radps for g in grids]),
        segments=sum(g.segments for g in grids),
        gaps=sum(g.gaps for g in grids),
    )
    return cat, np.concatenate(track_ids)


def _unframed(t_ns: NDArray[np.int64], step_ns: int, gap_ns: int) -> tuple[int, float]:
    """The samples of a track that no frame is made of: those of its gap-free stretches
    (split where samples lie over `gap_ns` apart, as `to_grid` splits them) that hold no
    grid time. Returns their count and the seconds the runs of such stretches span."""
    t = np.asarray(t_ns, np.int64)
    if t.size == 0:
        return 0, 0.0
    breaks = np.flatnonzero(np.diff(t) > gap_ns) + 1
    first, last = np.r_[0, breaks], np.r_[breaks, t.size] - 1
    short = np.flatnonzero(-(-t[first] // step_ns) * step_ns > t[last])
    if short.size == 0:
        return 0, 0.0
    samples = int((last[short] - first[short] + 1).sum())
    new_run = np.r_[True, np.diff(short) > 1]
    run_first = short[new_run]
    run_last = short[np.r_[new_run[1:], True]]
    return samples, float((t[last[run_last]] - t[first[run_first]]).sum()) / 1e9


def _count_unframed(
    tracks: list[PoseTrack], roles: Roles, cfg: IngestConfig, rec: Recording, drops: DropCounts
) -> str:
    """Count in `drops` the pose samples that made no frame, and warn of pose streams too
    slow for the gap rule, naming their rate and the `max_gap_s` that would keep them.
    Returns that warning ("" if none)."""
    gap = _gap_ns(cfg, rec)
    names = roles.pose_tracks if len(roles.pose_tracks) == len(tracks) else ("pose",) * len(tracks)
    lost = 0
    slow: list[tuple[str, int, float]] = []  # topic, its samples, its median period (s)
    for name, tr in zip(names, tracks, strict=True):
        n, seconds = _unframed(tr.t_ns, cfg.grid_step_ns, gap)
        lost += n
        drops.short_stretch += n
        drops.short_stretch_s += seconds
        if n and len(tr) > 1:
            period_ns = float(np.median(np.diff(tr.t_ns)))
            if period_ns > gap:
                slow.append((name, len(tr), period_ns / 1e9))
    if not slow:
        return ""
    slowest_s = max(p for *_, p in slow)
    keep_gap_s = math.ceil(1.5 * slowest_s / 0.05 - 1e-9) * 0.05
    still = sum(
        _unframed(tr.t_ns, cfg.grid_step_ns, max(gap, round(keep_gap_s * 1e9)))[0] for tr in tracks
    )
    name, total, period = slow[0]
    who = (
        f"{name}: poses come at {1 / period:.2g} Hz (a median {period:.2f} s apart, "
        f"{total} samples)"
        if len(slow) == 1
        else f"{len(slow)} pose tracks come slower than {1 / slowest_s:.2g} Hz (e.g. {name}, "
        f"a median {period:.2f} s apart)"
    )
    warning = (
        f"{who}, slower than the grid can use: a pause over max_gap_s={cfg.max_gap_s:g} s "
        f"ends a segment, so {lost} pose sample(s) made no frame. --max-gap {keep_gap_s:g} "
        f"(max_gap_s in a config) would keep {lost - still} of them (poses are then interpolated "
        "across pauses up to that long)"
    )
    rec.warn(warning)
    return warning


# --------------------------------------------------------------------------- cameras
@dataclass(frozen=True)
class _Cameras:
    """The keyframe camera (colour if there is colour, else depth) and how depth maps into it."""

    camera: CameraIntrinsics
    depth: CameraIntrinsics
    t_body_camera: NDArray[np.float64]
    t_camera_depth: NDArray[np.float64] | None
    """T_C_D when depth must be registered into the colour camera; None when they coincide."""
    depth_unit_m: float


def _cameras(
    s: _Scan, roles: Roles, cfg: IngestConfig, rec: Recording, body: str, path: str
) -> _Cameras:
    override = None
    if cfg.intrinsics is not None:
        fx, fy, cx, cy = cfg.intrinsics
        override = (fx, fy, cx, cy)
    depth_cam = s.intrinsics.get("depth")
    color_cam = s.intrinsics.get("color") if roles.color else None
    if override is not None:
        known = depth_cam or color_cam
        w, h = (
            (known.width, known.height)
            if known is not None
            else s.sizes.get("color" if roles.color else "depth", (0, 0))
        )
        depth_cam = CameraIntrinsics(*override, width=w, height=h)
        color_cam = depth_cam if roles.color else None
    if depth_cam is None:
        depth_cam = color_cam
    if depth_cam is None:
        raise RoleError(
            f"{path}: no camera_info for the depth topic {roles.depth!r} (nor for colour); give "
            "the intrinsics with --set intrinsics=FX,FY,CX,CY (intrinsics = [fx, fy, cx, cy] in "
            "a config) or map a camera_info topic with --topic depth_info=TOPIC"
        )
    if roles.color and color_cam is None:
        color_cam = depth_cam
    camera = color_cam or depth_cam

    cam_topic = roles.color or roles.depth or ""
    cam_frame = s.frame_ids.get(cam_topic, "").lstrip("/")
    depth_frame = s.frame_ids.get(roles.depth or "", "").lstrip("/")

    # depth -> colour
    t_cd: NDArray[np.float64] | None = None
    if roles.color and roles.depth:
        if roles.color in s.stream_tf and roles.depth in s.stream_tf:
            # rs-record: each stream's tf/0 is the extrinsic from the reference stream to it
            # (p_stream = T p_reference), as librealsense's get_extrinsics
            t_cd = s.stream_tf[roles.color] @ np.linalg.inv(s.stream_tf[roles.depth])
        elif cam_frame and depth_frame and cam_frame != depth_frame:
            t_cd = s.tf.static_transform(cam_frame, depth_frame)
        if t_cd is None and depth_cam != color_cam:
            rec.warn(
                "colour and depth have different camera models but no extrinsic between them; "
                "depth is resampled as if the cameras coincided"
            )
            t_cd = np.eye(4)
        if t_cd is not None and np.allclose(t_cd, np.eye(4), atol=1e-9) and depth_cam == color_cam:
            t_cd = None

    # body -> camera
    if cfg.camera_extrinsic is not None:
        e = cfg.camera_extrinsic
        t_bc = matrix(np.array(e[:3]), np.array(e[3:]))
    elif rec.extras().camera_extrinsic is not None:
        t_bc = np.asarray(rec.extras().camera_extrinsic)
    elif cfg.static_pose:
        t_bc = optical_extrinsic()
    else:
        if not body and cam_frame:
            roots = [r for r in s.tf.roots() if s.tf.path(r, cam_frame) is not None]
            if len(roots) == 1:
                body = roots[0]
                rec.warn(
                    f"the pose topic names no body frame; taking the tf root {body!r} "
                    "(--pose-frame FRAME chooses another)"
                )
        found = s.tf.static_transform(body, cam_frame) if body and cam_frame else None
        if found is None:
            raise RoleError(
                f"{path}: no camera extrinsic: tf has no chain from the body frame "
                f"{body or '(unknown)'!r} to the camera frame {cam_frame or '(unknown)'!r} "
                f"(tf frames: {', '.join(sorted(s.tf.frames())) or 'none'}). Record /tf_static, "
                "pass --pose-frame FRAME, or --set camera_extrinsic=x,y,z,qx,qy,qz,qw"
            )
        t_bc = found

    unit = cfg.depth_unit_m or s.depth_unit_m or 0.001
    return _Cameras(camera, depth_cam, t_bc, t_cd, unit)


# --------------------------------------------------------------------------- keyframes
def _nearest(stamps: list[ImageStamp], times: NDArray[np.int64], tol_ns: int) -> NDArray[np.int64]:
    """Index of the stamp nearest each time, or -1 where none is within tolerance."""
    if not stamps:
        return np.full(times.shape, -1, np.int64)
    st = np.array([s.t_ns for s in stamps], dtype=np.int64)
    i = np.clip(np.searchsorted(st, times), 1, max(st.size - 1, 1))
    lo = np.clip(i - 1, 0, st.size - 1)
    hi = np.clip(i, 0, st.size - 1)
    pick = np.where(np.abs(st[lo] - times) <= np.abs(st[hi] - times), lo, hi)
    return np.where(np.abs(st[pick] - times) <= tol_ns, pick, -1)


def _pair_images(
    stamps: dict[str, list[ImageStamp]], roles: Roles, cfg: IngestConfig
) -> tuple[list[ImageStamp], dict[str, NDArray[np.int64]], int]:
    """The depth images a keyframe may take, each with the colour and label images taken with
    it: the ones nearest the depth image's own stamp, within `color_depth_tolerance_s`.

    With a colour stream, a depth image without colour that close is left out (and counted:
    the third value). Returns those depth images (sorted by time) and, for each, the index of
    its colour and semantic image in `stamps` (-1: none)."""
    depth = stamps.get("depth", [])
    t_depth = np.array([st.t_ns for st in depth], dtype=np.int64)
    tol = round(cfg.color_depth_tolerance_s * 1e9)
    partner = {role: _nearest(stamps.get(role, []), t_depth, tol) for role in ("color", "semantic")}
    if not roles.color:
        return depth, partner, 0
    keep = np.flatnonzero(partner["color"] >= 0)
    return (
        [depth[int(i)] for i in keep],
        {role: p[keep] for role, p in partner.items()},
        int(t_depth.size - keep.size),
    )


def _sorted_unique(stamps: list[ImageStamp], drops: DropCounts) -> list[ImageStamp]:
    out: list[ImageStamp] = []
    for st in sorted(stamps, key=lambda s: s.t_ns):
        if out and out[-1].t_ns == st.t_ns:
            drops.duplicate += 1
            continue
        out.append(st)
    return out


def _no_keyframe_reason(
    stamps: dict[str, list[ImageStamp]], roles: Roles, cfg: IngestConfig
) -> str:
    """Why no frame could become a keyframe: the images' times and the tolerances."""
    tol = cfg.image_tolerance_s
    depth = np.array([s.t_ns for s in stamps.get("depth", [])], dtype=np.int64)
    color = np.array([s.t_ns for s in stamps.get("color", [])], dtype=np.int64)
    if roles.color and color.size and depth.size:
        i = np.clip(np.searchsorted(color, depth), 0, color.size - 1)
        j = np.clip(i - 1, 0, color.size - 1)
        gap = np.minimum(np.abs(color[i] - depth), np.abs(color[j] - depth)).min() / 1e9
        if gap > cfg.color_depth_tolerance_s:
            return (
                "no keyframe: no depth image has a colour image within "
                f"color_depth_tolerance_s={cfg.color_depth_tolerance_s} s of its stamp (the "
                f"closest colour and depth images are {gap:.3f} s apart); if they were taken "
                f"together, raise it: --set color_depth_tolerance_s={2 * gap:.3g}"
            )
    if not color.size and roles.color:
        return f"no keyframe: the colour topic {roles.color!r} has no message"
    return (
        f"no keyframe: no frame has its images within image_tolerance_s={tol} s (raise it: "
        "--image-tolerance SECONDS), or the images lie outside the pose stream's time span"
    )


class _Floors:
    """The floor's normal (`floor_normal`) of every `every`-th keyframe's depth, in the
    dataset's world, for the up check; about FLOOR_SAMPLES keyframes a recording."""

    def __init__(self, keyframes: int) -> None:
        self.every = max(1, keyframes // FLOOR_SAMPLES)
        self.looked = 0
        self.normals: list[NDArray[np.float64]] = []

    def add(self, job: _KeyframeJob, depth: NDArray[np.float32], cam: CameraIntrinsics) -> None:
        if job.index % self.every:
            return
        self.looked += 1
        n = floor_normal(depth, cam, job.t_world_camera)
        if n is not None:
            self.normals.append(n)

    def estimate(self, r_up: NDArray[np.float64]) -> UpEstimate | None:
        """Up in the source's world (`r_up` takes the source's vectors to the dataset's)."""
        est = up_from_floors(self.normals, self.looked)
        return None if est is None else dataclasses.replace(est, up=r_up.T @ est.up)


FLOOR_SAMPLES = 24
"""About this many keyframes of a recording are looked at for the floor."""


@dataclass
class _KeyframeJob:
    index: int
    frame_index: int
    t_ns: int
    image_t_ns: int
    t_world_camera: NDArray[np.float64]
    parts: dict[str, Any] = field(default_factory=dict)
    needs: set[str] = field(default_factory=set)


def _encode_jpeg(rgb: NDArray[np.uint8], quality: int) -> bytes:
    ok, buf = cv2.imencode(
        ".jpg", np.ascontiguousarray(rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    if not ok:
        raise RuntimeError("OpenCV failed to encode a JPEG")
    return buf.tobytes()


def _encode_labels(labels: NDArray[np.uint8]) -> bytes:
    ok, buf = cv2.imencode(".png", labels)
    if not ok:
        raise RuntimeError("OpenCV failed to encode a label PNG")
    return buf.tobytes()


def _fit(img: NDArray[Any], cam: CameraIntrinsics, what: str, topic: str) -> NDArray[Any]:
    h, w = img.shape[:2]
    if (cam.width, cam.height) not in ((w, h), (0, 0)):
        raise DecodeError(
            f"{what} image on {topic!r} is {w}x{h} but its camera model says "
            f"{cam.width}x{cam.height}; fix camera_info, or give the image's own with --set "
            "intrinsics=FX,FY,CX,CY"
        )
    return img


def _png_size(png: bytes) -> tuple[int, int]:
    """(width, height) from a PNG's header."""
    return int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")


class _KeyframeWriter:
    """Keyframe rows written in order, a few at a time, to a Parquet file."""

    def __init__(self, path: Path, recording_id: str) -> None:
        self.writer = pq.ParquetWriter(path, KEYFRAMES_SCHEMA, **parquet_options(KEYFRAMES_SCHEMA))
        self.recording_id = recording_id
        self.rows: list[dict[str, Any]] = []
        self.count = 0

    def add(self, job: _KeyframeJob, cam: CameraIntrinsics) -> None:
        self.rows.append(
            {
                "keyframe_index": self.count,
                "frame_index": job.frame_index,
                "t_ns": job.t_ns,
                "image_t_ns": job.image_t_ns,
                "T_world_camera": job.t_world_camera.reshape(-1).tolist(),
                "fx": cam.fx,
                "fy": cam.fy,
                "cx": cam.cx,
                "cy": cam.cy,
                "width": cam.width or _png_size(job.parts["depth"])[0],
                "height": cam.height or _png_size(job.parts["depth"])[1],
                "color_jpeg": job.parts.get("color"),
                "depth_png_mm": job.parts["depth"],
                "semantic_png": None,
                "segmenter": None,
                "semantic_groundtruth_png": job.parts.get("semantic"),
            }
        )
        self.count += 1
        if len(self.rows) >= KEYFRAME_BATCH:
            self.flush()

    def flush(self) -> None:
        if self.rows:
            self.writer.write_table(pa.Table.from_pylist(self.rows, schema=KEYFRAMES_SCHEMA))
            self.rows = []

    def close(self) -> None:
        self.flush()
        self.writer.close()


def _write_keyframes(
    rec: Recording,
    roles: Roles,
    cfg: IngestConfig,
    cams: _Cameras,
    jobs: list[_KeyframeJob],
    locs: dict[str, list[Hashable]],
    path: Path,
    recording_id: str,
) -> tuple[list[int], _Floors]:
    """Second pass: fetch, decode, register, clean and encode the keyframes' images.

    Returns the frame indices of the keyframes written, and the floors their depth shows. A
    keyframe whose image cannot be read back (a damaged chunk: the reader warns and hands
    back no data) is left out, and the ones after it are numbered on."""
    wanted: dict[Hashable, list[tuple[_KeyframeJob, str]]] = defaultdict(list)
    for job in jobs:
        for role in job.needs:
            wanted[locs[role][job.index]].append((job, role))
    writer = _KeyframeWriter(path, recording_id)
    floors = _Floors(len(jobs))
    done: dict[int, _KeyframeJob | None] = {}
    written: list[int] = []
    next_out = 0
    try:
        for msg in rec.fetch(wanted):
            for job, role in wanted.get(msg.locator, []):
                if msg.data is None:
                    done[job.index] = None
                    continue
                if done.get(job.index, job) is None:
                    continue
                if role == "depth":
                    depth = _depth_image(msg, cfg, cams)
                    floors.add(job, depth, cams.camera)
                    job.parts[role] = encode_depth_png(depth)
                else:
                    job.parts[role] = _encode_part(msg, role, cfg, cams)
                if job.needs <= job.parts.keys():
                    done[job.index] = job
            while next_out in done:
                ready = done.pop(next_out)
                if ready is not None:
                    writer.add(ready, cams.camera)
                    written.append(ready.frame_index)
                next_out += 1
        left = len(jobs) - len(written)
        if left:
            rec.warn(f"{left} keyframe(s) left out: their images could not be read back")
    finally:
        writer.close()
    return written, floors


def _encode_part(msg: RawMessage, role: str, cfg: IngestConfig, cams: _Cameras) -> bytes:
    if role == "color":
        rgb = _fit(decode_color(msg), cams.camera, "colour", msg.topic)
        return _encode_jpeg(rgb, cfg.jpeg_quality)
    if role == "semantic":
        return _encode_labels(decode_labels(msg))
    return encode_depth_png(_depth_image(msg, cfg, cams))


def _depth_image(msg: RawMessage, cfg: IngestConfig, cams: _Cameras) -> NDArray[np.float32]:
    """A depth message as the keyframe keeps it: m, in the keyframe camera, cleaned."""
    depth = _fit(decode_depth(msg, cams.depth_unit_m), cams.depth, "depth", msg.topic)
    if cams.t_camera_depth is not None:
        depth = register_depth(depth, cams.depth, cams.camera, cams.t_camera_depth)
    return clean_depth(depth, cfg.depth_max_m, cfg.canny_low, cfg.canny_high, cfg.canny_dilate_px,
                       cfg.canny_width)  # fmt: skip


# --------------------------------------------------------------------------- one recording
def _frames_table(
    recording_id: str,
    grid: Grid,
    track_id: NDArray[np.int32],
    is_kf: NDArray[np.bool_],
    joints: NDArray[np.float64] | None,
) -> pa.Table:
    n = len(grid)

    def vec(a: NDArray[np.float64], k: int) -> pa.Array:
        return pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1), pa.float64()), k)

    cols = {
        "frame_index": pa.array(np.arange(n, dtype=np.int32)),
        "t_ns": pa.array(grid.t_ns),
        "segment_id": pa.array(grid.segment_id),
        "position_m": vec(grid.position_m, 3),
        "orientation_xyzw": vec(grid.orientation_xyzw, 4),
        "velocity_mps": vec(grid.velocity_mps, 3),
        "angular_velocity_radps": vec(grid.angular_velocity_radps, 3),
        "is_keyframe": pa.array(is_kf),
        "keyframe_index": pa.array(latest_keyframe_index(is_kf)),
        "track_id": pa.array(track_id),
    }
    table = pa.table(cols, schema=FRAMES_SCHEMA)
    if joints is not None:
        k = joints.shape[1]
        arr = pa.FixedSizeListArray.from_arrays(pa.array(joints.reshape(-1)), k)
        table = table.append_column("joint_positions_rad", arr)
    return table


def _joints_on_grid(s: _Scan, grid: Grid) -> NDArray[np.float64] | None:
    """(N, J) joint positions at the frame times, each joint from its own series, in the
    order of `s.joint_names`."""
    if not s.joint_names or len(grid) == 0:
        return None
    cols = []
    for name in s.joint_names:
        t = np.array(s.joints[name][0], dtype=np.int64)
        q = np.array(s.joints[name][1], dtype=np.float64)
        order = np.argsort(t, kind="stable")
        t, q = t[order], q[order]
        cols.append(
            np.interp((grid.t_ns - t[0]).astype(np.float64), (t - t[0]).astype(np.float64), q)
        )
    return np.stack(cols, axis=1)


def _process(
    rec: Recording,
    ds: Dataset,
    cfg: IngestConfig,
    recording_id: str,
    report: RecordingReport,
    progress: ProgressFn | None,
    strict_topics: bool = True,
) -> dict[str, Any]:
    path = str(rec.path)
    drops = report.dropped
    topics = rec.topics()
    cfg = config_for(rec, cfg)
    roles = recording_roles(rec, cfg, strict=strict_topics)
    for note in roles.notes:
        rec.warn(note)
    require_roles(roles, cfg, topics, path)
    scan = _scan(rec, roles, cfg, drops, progress)
    tracks, body, pose_up = _tracks(scan, roles, cfg, drops, rec)
    stamps = {role: _sorted_unique(lst, drops) for role, lst in scan.stamps.items()}
    cams = None
    if not cfg.pose_only and roles.depth:
        if not stamps.get("depth"):
            raise RecordingError(f"{path}: the depth topic {roles.depth!r} has no message")
        cams = _cameras(scan, roles, cfg, rec, body, path)
    levelling = None
    if cfg.world_up == FLOOR_UP:
        tracks, levelling = _level_by_floor(rec, cfg, cams, stamps, tracks, path)
    grid, track_id = _grid(tracks, cfg, rec)
    too_slow = _count_unframed(tracks, roles, cfg, rec, drops)
    if len(grid) == 0:
        raise RecordingError(
            f"{path}: the poses span less than one {1 / cfg.fps:.3f} s grid step between gaps; "
            "no frame can be made" + (f" ({too_slow})" if too_slow else "")
        )
    if not cfg.static_pose:  # a still camera is what --static-pose asks for
        spans = span_ids(grid.segment_id, track_id)
        for w in check_walk(grid.t_ns, spans, grid.position_m, grid.orientation_xyzw):
            rec.warn(w)
    is_kf = np.zeros(len(grid), dtype=bool)
    jobs: list[_KeyframeJob] = []
    locs: dict[str, list[Hashable]] = {}
    if cams is not None:
        # each depth image with the colour (and labels) taken with it; a frame takes the
        # nearest such depth image, and the keyframe's pose is at that depth image's stamp
        depth_imgs, partner, report.unpaired_depth = _pair_images(stamps, roles, cfg)
        near_depth = _nearest(depth_imgs, grid.t_ns, round(cfg.image_tolerance_s * 1e9))
        has = near_depth >= 0
        t_wb = matrix(grid.position_m, grid.orientation_xyzw)
        is_kf, drops.keyframe_without_images = select_keyframes(
            t_wb @ cams.t_body_camera,
            grid.segment_id,
            has,
            cfg.keyframe_angle_deg,
            cfg.keyframe_distance_m,
        )
        if not is_kf.any():
            rec.warn(_no_keyframe_reason(stamps, roles, cfg))
        track_of_segment = {
            int(sg): int(tk) for sg, tk in zip(grid.segment_id, track_id, strict=True)
        }
        picked: dict[str, list[Hashable]] = {r: [] for r in ("color", "depth", "semantic")}
        for k, fi in enumerate(np.flatnonzero(is_kf)):
            di = int(near_depth[fi])
            idx = {"depth": di, **{role: int(partner[role][di]) for role in partner}}
            needs = {role for role, i in idx.items() if i >= 0}
            for role, i in idx.items():
                picked[role].append(stamps[role][i].locator if i >= 0 else None)
            t_img = depth_imgs[di].t_ns
            # the pose at the image's time, from this frame's segment only: never across a gap
            seg_track = segment_around(
                tracks[track_of_segment[int(grid.segment_id[fi])]],
                int(grid.t_ns[fi]),
                _gap_ns(cfg, rec),
            )
            pos, quat = interpolate_pose(seg_track, t_img)
            t_wc = matrix(pos, quat) @ cams.t_body_camera
            jobs.append(_KeyframeJob(k, int(fi), int(grid.t_ns[fi]), t_img, t_wc, needs=needs))
        locs = picked

    frames_target = ds.table_path("frames", recording_id)
    kf_target = ds.table_path("keyframes", recording_id)
    joints = _joints_on_grid(scan, grid)
    with atomic_path(frames_target) as frames_tmp, atomic_path(kf_target) as kf_tmp:
        if cams is not None and jobs:
            written, floors = _write_keyframes(
                rec, roles, cfg, cams, jobs, locs, kf_tmp, recording_id
            )
            levelled = cfg.static_pose or cfg.world_up == FLOOR_UP
            depth_up = None if levelled else floors.estimate(world_up_rotation(cfg.world_up))
            if len(written) < len(jobs):  # the frames name only the keyframes that exist
                is_kf = np.zeros(len(grid), dtype=bool)
                is_kf[written] = True
        else:
            pq.write_table(KEYFRAMES_SCHEMA.empty_table(), kf_tmp, compression="zstd")
            written, depth_up = [], None
        # up: the floor in the keyframes' depth where it shows, else what the poses suggest
        told = (
            None if cfg.world_up == FLOOR_UP else check_world_up(cfg.world_up, depth_up or pose_up)
        )
        if told and depth_up is not None and cfg.world_up_check == "error":
            # the floor says another axis is up: frames from this world would be tilted, so
            # the recording fails here, its temporaries removed and any earlier tables kept
            raise RecordingError(
                f"{path}: {told}; or ingest it as it is, with a warning: --set "
                'world_up_check=warn (IngestConfig(world_up_check="warn"))'
            )
        n_kf = len(written)
        pq.write_table(
            _frames_table(recording_id, grid, track_id, is_kf, joints),
            frames_tmp,
            compression="zstd",
        )
        # the recording leaves the dataset (no marker) before its old tables are replaced;
        # its panoramas were built from the old frames, so they go before the new frames land
        # (its labels go with the old keyframes' table; the new marker has no `vm` entry)
        ds.marker_path(recording_id).unlink(missing_ok=True)
        _remove_vm(ds, recording_id)
    if told:
        rec.warn(told)
    report.frames, report.keyframes = len(grid), n_kf
    # segments = tracks + gaps: a gap is a pause between two segments of one track (pauses
    # around stretches that made no frame are counted with those, as short_stretch)
    report.tracks = int(np.unique(track_id).size)
    report.segments, report.gaps = grid.segments, grid.segments - report.tracks
    report.warnings.extend(rec.warnings)
    return {
        "roles": {
            k: v
            for k, v in {
                "pose": ",".join(roles.pose_tracks)
                if len(roles.pose_tracks) < 5
                else f"{len(roles.pose_tracks)} tracks",
                "color": roles.color,
                "depth": roles.depth,
                "semantic": roles.semantic,
                "joints": roles.joints,
            }.items()
            if v
        },
        "joint_names": scan.joint_names,
        "messages_read": scan.messages,
        "camera": None
        if cams is None
        else {
            "fx": cams.camera.fx,
            "fy": cams.camera.fy,
            "cx": cams.camera.cx,
            "cy": cams.camera.cy,
            "width": cams.camera.width,
            "height": cams.camera.height,
            "T_body_camera": cams.t_body_camera.reshape(-1).tolist(),
            "depth_registered": cams.t_camera_depth is not None,
            "depth_unit_m": cams.depth_unit_m,
        },
        **({"world_levelling": levelling} if levelling else {}),
        "tracks": len(tracks),
        # track_id -> its pose topic (ETH/UCY: /ped/<pedestrian id>)
        **({"track_topics": list(roles.pose_tracks)} if len(tracks) > 1 else {}),
        "effective_config": cfg.to_dict(),
    }


def _config(config: IngestConfig | Mapping[str, Any] | None) -> IngestConfig:
    """An IngestConfig, or a mapping of its settings (as a TOML's [ingest] holds them)."""
    if config is None:
        return IngestConfig()
    if isinstance(config, IngestConfig):
        return config
    if isinstance(config, Mapping):
        return IngestConfig.from_dict(config)
    raise ConfigError(
        f"config must be an IngestConfig or a mapping of its settings, got "
        f"{type(config).__name__}; pass IngestConfig(...) or a dict such as "
        "{'max_gap_s': 0.5}"
    )


def ingest_recording(
    source: str | Path,
    dataset: str | Path | Dataset,
    config: IngestConfig | Mapping[str, Any] | None = None,
    recording_id: str | None = None,
    force: bool = False,
    progress: ProgressFn | None = None,
    threaded_hash: bool = True,
    split: str | None = None,
    topic_fallback: bool = False,
) -> RecordingReport:
    """Ingest one recording into a dataset; never raises for a bad recording (see `.status`).

    The source's SHA-256 is computed from the bytes the first pass reads (the file is read
    once); `threaded_hash` runs it on a thread of its own, worth it while cores are idle.

    `split` (`train`, `val`, `test`, or `none` to clear it) is recorded in the marker, over
    the sidecar's (`<source>.json`, as egonav-synth writes). None keeps a split an earlier run
    was asked for, else takes the sidecar's, else keeps the one recorded (docs/ingest.md). The
    split is no part of the config hash: changing it on a recording already done rewrites the
    marker only, nothing is decoded again.

    Another process ingesting or building the same recording of the dataset is waited for
    (`Dataset.recording_lock`); once it is done, this one finds its work and skips it."""
    cfg = _config(config)
    rid = recording_id or recording_id_for(Path(source))
    try:
        ds = (
            dataset
            if isinstance(dataset, Dataset)
            else Dataset.create_or_open(dataset, cfg.to_dict(), cfg.fps)
        )
    except EgonavDataError as exc:
        return RecordingReport(str(source), rid, "failed", str(exc))
    except OSError as exc:
        return RecordingReport(str(source), rid, "failed", f"{type(exc).__name__}: {exc}")
    with ds.recording_lock(rid):
        return _ingest_recording(
            source, ds, cfg, rid, force, progress, threaded_hash, split, topic_fallback
        )


def _ingest_recording(
    source: str | Path,
    ds: Dataset,
    cfg: IngestConfig,
    rid: str,
    force: bool,
    progress: ProgressFn | None,
    threaded_hash: bool,
    split: str | None,
    topic_fallback: bool,
) -> RecordingReport:
    """`ingest_recording` with the dataset open and the recording's lock held."""
    src = Path(source)
    t0 = time.perf_counter()
    report = RecordingReport(str(src), rid, "failed")
    opened: Recording | None = None
    try:
        if not src.exists():
            raise RecordingError(f"recording {str(src)!r} does not exist")
        ds.remove_temporaries(rid)
        old = ds.marker(rid)
        report.split, split_from = _resolve_split(src, split, old, report)
        if old and not force and old.get("source") not in (None, str(src.resolve())):
            raise RecordingError(
                f"the dataset already holds a recording {rid!r} made from {old.get('source')}; "
                f"{str(src)!r} would replace it. Rename one of the files, ingest them together "
                "in one call (ids are then made unique), or pass --force to replace it"
            )
        if (
            old
            and old.get("status") == "done"
            and not force
            and old.get("config_hash") == cfg.hash()
            and old.get("source_sha256") == sha256_of(src)
        ):
            counts = old.get("counts", {})
            report.status = "skipped"
            report.frames = int(counts.get("frames", 0))
            report.keyframes = int(counts.get("keyframes", 0))
            report.segments = int(counts.get("segments", 0))
            report.gaps = int(counts.get("gaps", 0))
            report.tracks = int(counts.get("tracks", old.get("tracks", 1)))
            report.unpaired_depth = int(counts.get("unpaired_depth", 0))
            for k, v in dict(counts.get("dropped_messages", {})).items():
                if hasattr(report.dropped, k):
                    kind = type(getattr(report.dropped, k))
                    setattr(report.dropped, k, kind(v))
            if (old.get("split"), old.get("split_from")) != (report.split, split_from):
                if old.get("split") != report.split:  # only the marker changes, not the frames
                    report.warnings.append(
                        f"split set to {report.split or 'none'} (was "
                        f"{old.get('split') or 'none'}); the recording was not read again"
                    )
                marker = {**old, "split": report.split, "split_from": split_from}
                write_json_atomic(ds.marker_path(rid), marker)
            return report
        with open_recording(src, threaded_hash=threaded_hash) as rec:
            if isinstance(rec, TumTrajectoryRecording) and not cfg.tum_camera_poses:
                rec = TumTrajectoryRecording(Path(src), camera_poses=False)  # body poses
            opened = rec
            details = _process(rec, ds, cfg, rid, report, progress, not topic_fallback)
            digest = rec.sha256()
        report.status = "done"
        report.seconds = time.perf_counter() - t0
        write_json_atomic(
            ds.marker_path(rid),
            {
                "recording_id": rid,
                "source": str(src.resolve()),
                "source_format": rec.format,
                "source_sha256": digest,
                "config_hash": cfg.hash(),
                "config": cfg.to_dict(),
                "status": "done",
                "split": report.split,
                "split_from": split_from,
                "counts": {
                    "frames": report.frames,
                    "keyframes": report.keyframes,
                    "segments": report.segments,
                    "gaps": report.gaps,
                    "tracks": report.tracks,
                    "unpaired_depth": report.unpaired_depth,
                    "dropped_messages": report.dropped.as_dict(),
                },
                "warnings": report.warnings,
                "tool_version": __version__,
                "ingested_unix_s": round(time.time(), 3),
                "seconds": round(report.seconds, 3),
                **details,
            },
        )
    except EgonavDataError as exc:
        report.status, report.reason = "failed", str(exc)
    except (OSError, MemoryError) as exc:
        report.status, report.reason = "failed", f"{type(exc).__name__}: {exc}"
    except Exception as exc:  # a bug of ours: report it, keep the batch going
        report.status = "failed"
        report.reason = (
            f"internal error ({type(exc).__name__}: {exc}); please report it with "
            f"this trace: {traceback.format_exc(limit=4).strip()}"
        )
    if report.status == "failed" and opened is not None:
        damage = [w for w in opened.warnings if "corrupt" in w or "truncated" in w]
        if damage:
            report.reason += f" (the file is damaged: {'; '.join(damage)})"
        report.warnings.extend(w for w in opened.warnings if w not in report.warnings)
    report.seconds = time.perf_counter() - t0
    return report


def _remove_vm(ds: Dataset, recording_id: str) -> None:
    """Delete a recording's `vm/` partition (and `vm/` itself once empty)."""
    folder = ds.table_path("vm", recording_id).parent
    with contextlib.suppress(FileNotFoundError):
        shutil.rmtree(folder)
    with contextlib.suppress(OSError):  # not empty: other recordings' panoramas
        folder.parent.rmdir()


def _sidecar_split(src: Path) -> str | None:
    """The `split` of the source's sidecar `<source>.json` (egonav-synth writes one), if any."""
    sidecar = Path(str(src) + ".json")
    if not sidecar.is_file():
        return None
    try:
        data = json.loads(sidecar.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(data, dict) or data.get("split") is None:
        return None
    try:
        return check_split(str(data["split"]))
    except ConfigError as exc:
        raise RecordingError(f"{sidecar}: {exc}") from None


def _resolve_split(
    src: Path, split: str | None, old: dict[str, Any] | None, report: RecordingReport
) -> tuple[str | None, str | None]:
    """The split to record and where it came from (`option`, `sidecar`, or None): the one
    asked for (over the sidecar's); else one asked for by an earlier run (it stands until
    another is asked for); else the sidecar's; else the one recorded before."""
    sidecar = _sidecar_split(src)
    if split is not None:
        chosen = check_split(split)
        if sidecar is not None and chosen != sidecar:
            report.warnings.append(
                f"split {chosen or 'none'} as asked, over the sidecar's {sidecar!r}"
            )
        return chosen, "option"
    previous = old.get("split") if old else None
    previous = previous if previous in SPLITS else None
    if old and old.get("split_from") == "option":
        return previous, "option"
    if sidecar is not None:
        return sidecar, "sidecar"
    return previous, (old.get("split_from") if old and previous else None)


# --------------------------------------------------------------------------- batches
_ID_SAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def recording_id_for(path: Path) -> str:
    """A recording's id: its file or folder name without extension, made path-safe."""
    name = path.name if path.is_dir() else path.stem
    return typed_safe_id(_ID_SAFE.sub("_", name).strip("._") or "recording")


def assign_ids(paths: Sequence[Path]) -> list[str]:
    """Ids unique across the batch: colliding names keep their extension, then take parent
    folder names in front."""
    ids = [recording_id_for(p) for p in paths]
    counts: dict[str, int] = defaultdict(int)
    for i in ids:
        counts[i] += 1
    ids = [
        typed_safe_id(_ID_SAFE.sub("_", p.name).strip("._")) if counts[i] > 1 else i
        for i, p in zip(ids, paths, strict=True)
    ]
    depth = 0
    while len(set(ids)) < len(ids) and depth < 32:
        depth += 1
        counts = defaultdict(int)
        for i in ids:
            counts[i] += 1
        for k, p in enumerate(paths):
            if counts[ids[k]] > 1:
                parents = [_ID_SAFE.sub("_", q.name) for q in p.resolve().parents][:depth][::-1]
                ids[k] = typed_safe_id("_".join([*parents, _ID_SAFE.sub("_", p.name).strip("._")]))
    return ids


def parse_shard(spec: str | tuple[int, int] | None) -> tuple[int, int] | None:
    """`I/N` (0 <= I < N) to (I, N)."""
    if spec is None or isinstance(spec, tuple):
        return spec
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", spec)
    if not m or int(m.group(2)) < 1 or int(m.group(1)) >= int(m.group(2)):
        raise ConfigError(
            f"--shard must be I/N with 0 <= I < N (e.g. 0/4; with Slurm: "
            f"$SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT), got {spec!r}"
        )
    return int(m.group(1)), int(m.group(2))


def _worker(
    source: str,
    root: str,
    cfg_dict: dict[str, Any],
    rid: str,
    force: bool,
    threaded_hash: bool,
    split: str | None = None,
    topic_fallback: bool = False,
) -> RecordingReport:
    return ingest_recording(
        source,
        Dataset.open(root),
        IngestConfig.from_dict(cfg_dict),
        rid,
        force,
        threaded_hash=threaded_hash,
        split=split,
        topic_fallback=topic_fallback,
    )


def ingest(
    sources: str | Path | Iterable[str | Path],
    output: str | Path,
    config: IngestConfig | Mapping[str, Any] | None = None,
    *,
    workers: int = 1,
    shard: str | tuple[int, int] | None = None,
    force: bool = False,
    progress: bool = False,
    split: str | None = None,
) -> IngestReport:
    """Ingest recordings (files, or folders searched for them; one path or several) into the
    dataset at `output`.

    `split` (`train`, `val`, `test`; `none` clears it) is recorded for every recording, over
    their sidecars' (see `ingest_recording`). Bad recordings are reported as failed and the
    rest go on. Raises only for a bad call: an output folder that is not a dataset
    (DatasetError), a bad `shard` or an unknown `split` (ConfigError). An interrupt
    (KeyboardInterrupt) abandons the recordings at hand, their temporaries removed and the
    worker processes stopped, and propagates; the recordings done stay, and a re-run
    finishes the rest.
    """
    cfg = _config(config)
    if workers < 1:
        raise ConfigError(f"workers must be at least 1, got {workers}")
    if split is not None:
        split = check_split(split) or "none"
    sh = parse_shard(shard)
    report = IngestReport(str(output))
    paths, bad = discover_sources(sources)
    if sh is not None:  # each shard names its share of the unreadable files, as of the rest
        bad = [item for k, item in enumerate(bad) if k % sh[1] == sh[0]]
    report.recordings.extend(
        RecordingReport(str(p), recording_id_for(p), "failed", reason) for p, reason in bad
    )
    if not paths and not Path(output).exists():
        return report  # nothing readable: no dataset folder made for it
    ds = Dataset.create_or_open(output, cfg.to_dict(), cfg.fps)
    ids = assign_ids(paths)
    fallback = len(paths) > 1  # a batch: a --topic that fits some recordings only
    todo = list(zip(paths, ids, strict=True))
    if sh is not None:
        todo = [item for k, item in enumerate(todo) if k % sh[1] == sh[0]]
    busy = min(workers, max(len(todo), 1))
    # a hashing thread pays while a core is idle; with every core ingesting it only competes
    threaded_hash = busy < (os.cpu_count() or 1)
    if workers == 1 or len(todo) <= 1:
        with tqdm(
            total=len(todo), unit="rec", disable=not progress, desc="recordings", position=0
        ) as bar:  # an interrupt unwinds the recording at hand: its temporaries go with it
            for p, rid in todo:
                with tqdm(
                    unit="msg", disable=not progress, desc=rid[:30], leave=False, position=1
                ) as msgs:
                    r = ingest_recording(
                        p,
                        ds,
                        cfg,
                        rid,
                        force,
                        msgs.update,
                        threaded_hash=threaded_hash,
                        split=split,
                        topic_fallback=fallback,
                    )
                report.recordings.append(r)
                bar.update(1)
        _record_config(ds, cfg, report)
        return report
    calls = [
        (str(p), str(ds.root), cfg.to_dict(), rid, force, threaded_hash, split, fallback)
        for p, rid in todo
    ]
    report.recordings.extend(
        map_in_processes(
            _worker,
            calls,
            workers,
            "egonav_data.pipeline.ingest",
            lambda k, exc: RecordingReport(
                str(todo[k][0]), todo[k][1], "failed", f"worker process failed: {exc}"
            ),
            progress,
        )
    )  # an interrupt stops every worker (each unwinds its recording) before it gets here
    _record_config(ds, cfg, report)
    return report


def _record_config(ds: Dataset, cfg: IngestConfig, report: IngestReport) -> None:
    """`meta/info.json` holds the config (and fps) of a run that made recordings: the first
    such run's while a recording made with it remains. A run that made the folder but no
    recording (all failed, or stopped before any was done) leaves its config there only
    until a run makes one (docs/dataset.md)."""
    if not any(r.status in ("done", "skipped") for r in report.recordings):
        return
    try:
        held = IngestConfig.from_dict(ds.info.get("config") or {}).hash()
    except ConfigError:
        held = None  # written by another version: any done recording's config replaces it
    hashes = {m.get("config_hash") for m in ds.markers().values() if m.get("status") == "done"}
    if held not in hashes and cfg.hash() in hashes:
        ds.update_info({"config": cfg.to_dict(), "fps": cfg.fps})
