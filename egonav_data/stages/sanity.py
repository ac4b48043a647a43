"""Plausibility of a recording's poses for a walking person, and of the world's up axis.

Pure checks on arrays: each returns warnings, one line each, that name the value found and
what it suggests (wrong units, a wrong rate, a wrong axis, a still camera). Nothing here
changes the data; ingest reports the warnings with the recording.

Up is estimated two ways. From depth: the horizontal surfaces (floor, table tops, stairs) that
a keyframe's depth image shows, their normal taken to the world by the keyframe's pose, agreed
by enough keyframes (`floor_normal`, `up_from_floors`). From the poses alone: the plane a walk
keeps to, else the body's mean z axis (`estimate_up`). Ingest prefers the depth's, which is
direct and signed, and falls back on the poses' for pose-only recordings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ..types import CameraIntrinsics
from .semantics.geometric import patch_normals, pixel_rays

WALK_SPEED_MPS = (0.5, 2.0)
"""A walk's usual speeds; the median speed while moving should lie between them."""
TYPICAL_WALK_MPS = 1.4
MOVING_MPS = 0.2
"""Frames slower than this count as standing: left out of the median speed."""
MIN_MOVING_S = 2.0
"""Below this much time in motion the speed is not judged."""
HEADING_FLIP_DEG = 90.0
"""A yaw change between consecutive frames over this is a flip, not a turn..."""
FLIP_MAX_STEP_S = 0.2
"""...where the frames are at most this far apart (no person turns 90 degrees faster)."""
LEVEL_HEADING = 0.5
"""The heading's horizontal part must be at least this (pitch under 60 degrees) for a yaw."""
STILL_M = 0.05
"""A pose that never leaves a ball of this radius (m) around its median never moves."""
MIN_STILL_S = 1.0
UP_TOLERANCE_DEG = 30.0
"""The configured up axis may be this far from the estimate before ingest warns."""
MIN_GROUND_M = 2.0
"""The trajectory's second principal extent (m) from which its plane says where up is..."""
FLAT_RATIO = 0.2
"""...when its spread across the plane is at most this fraction of its spread within."""
MIN_BODY_Z = 0.8
"""The length of the body's mean z axis from which that axis is taken for up."""
MIN_SIDE = 0.3
"""The body's mean z axis must lean this far along a plane normal to tell up from down."""
FLOOR_CONE_DEG = 50.0
"""A worn camera is upright (roll and pitch under this): the normals of horizontal surfaces
below it lie within this of its optical -y axis, where the search for them starts."""
FLOOR_WIDTH_PX = 160
"""Depth images are read at about this width for the floor (every n-th pixel)."""
FLOOR_MIN_SHARE = 0.05
"""Horizontal surface must cover this share of a keyframe's pixels with normals."""
FLOOR_AGREE_DEG = 15.0
"""Keyframes whose floor normals lie this close to the consensus agree with it."""
FLOOR_MIN_KEYFRAMES = 3
"""At least this many keyframes, and a third of those looked at, must agree."""

AXES: dict[str, NDArray[np.float64]] = {
    f"{sign}{name}": s * np.eye(3)[k]
    for k, name in enumerate("xyz")
    for sign, s in (("+", 1.0), ("-", -1.0))
}
"""`world_up` values and their unit vectors."""


@dataclass(frozen=True)
class UpEstimate:
    """Where up points in the pose source's world, as the poses suggest it.

    up: (3,) unit vector in the source world; `how`: what it comes from; `signed`: False when
    only the axis is known (up or down along it is not)."""

    up: NDArray[np.float64]
    how: str
    signed: bool = True
    by: str = "the poses"
    """What suggests it, for the warning: the poses, or the depth images."""


def estimate_up(
    position_m: NDArray[np.float64], orientation_xyzw: NDArray[np.float64]
) -> UpEstimate | None:
    """The up direction of a walking trajectory's world, or None when the poses do not say.

    position_m: (N, 3) m, orientation_xyzw: (N, 4) of T_W_B, in the source world. A walk
    keeps to a floor: where it spans enough ground (`MIN_GROUND_M`) and stays flat across it
    (`FLAT_RATIO`), up is the normal of that plane (the smallest principal axis of the
    positions), turned to the side of the body's z axes. Otherwise up is the body's mean z
    axis where the body stays upright (`MIN_BODY_Z`); a camera's pitch biases that one."""
    pos = np.asarray(position_m, np.float64).reshape(-1, 3)
    quat = np.asarray(orientation_xyzw, np.float64).reshape(-1, 4)
    if pos.shape[0] < 10:
        return None
    body_z = Rotation.from_quat(quat).as_matrix()[:, :, 2].mean(axis=0)
    centred = pos - pos.mean(axis=0)
    var, vec = np.linalg.eigh(centred.T @ centred / pos.shape[0])
    spread = np.sqrt(np.maximum(var, 0.0))
    extent = float(np.ptp(centred @ vec[:, 1]))
    if extent >= MIN_GROUND_M and spread[0] <= FLAT_RATIO * spread[1]:
        normal = vec[:, 0]
        side = float(normal @ body_z)
        how = f"the normal of the plane the trajectory keeps to over {extent:.1f} m"
        if abs(side) < MIN_SIDE:
            return UpEstimate(normal, how, signed=False)
        return UpEstimate(normal * math.copysign(1.0, side), how)
    strength = float(np.linalg.norm(body_z))
    if strength >= MIN_BODY_Z:
        return UpEstimate(body_z / strength, "the body's mean z axis")
    return None


def floor_normal(
    depth_m: NDArray[np.floating], camera: CameraIntrinsics, t_world_camera: NDArray[np.float64]
) -> NDArray[np.float64] | None:
    """Up (3,) in the world as one depth image's horizontal surfaces show it, or None.

    depth_m: (H, W) m, 0 where invalid, in `camera`; t_world_camera: (4, 4) T_W_C, optical
    axes (y down). Surface normals at the geometric segmenter's patch scale, turned towards
    the camera; up is where the normals below the camera gather, found by a mean shift that
    starts at the camera's -y axis within FLOOR_CONE_DEG and narrows to 10 degrees. None where
    that direction holds under FLOOR_MIN_SHARE of the pixels (no floor in view)."""
    full = np.asarray(depth_m, np.float32)
    s = max(1, round(full.shape[1] / FLOOR_WIDTH_PX))
    d = np.ascontiguousarray(full[::s, ::s])
    valid = d > 0
    if int(valid.sum()) < 500:
        return None
    h, w = d.shape
    rx, ry = pixel_rays(w, h, s, camera.fx, camera.fy, camera.cx, camera.cy)
    x = np.where(valid, rx * d, 0.0).astype(np.float32)
    y = np.where(valid, ry * d, 0.0).astype(np.float32)
    n, inv_norm, ok = patch_normals(x, y, d, valid, 2)
    if int(ok.sum()) < 500:
        return None
    unit = (n[:, ok] * inv_norm[ok]).astype(np.float64)  # (3, M)
    toward = (unit[0] * x[ok] + unit[1] * y[ok] + unit[2] * d[ok]) > 0
    unit[:, toward] *= -1.0  # every normal faces the camera
    up = np.array([0.0, -1.0, 0.0])
    need = FLOOR_MIN_SHARE * unit.shape[1]
    for cone in (FLOOR_CONE_DEG, 20.0, 10.0):
        near = unit[:, up @ unit > math.cos(math.radians(cone))]
        if near.shape[1] < need:
            return None
        up = near.mean(axis=1)
        up /= np.linalg.norm(up)
    if int((up @ unit > math.cos(math.radians(10.0))).sum()) < need:
        return None
    return np.asarray(t_world_camera, np.float64)[:3, :3] @ up


def up_from_floors(
    normals: list[NDArray[np.float64]], looked: int, what: str = "keyframes' depth"
) -> UpEstimate | None:
    """The up that the keyframes' floors agree on (`floor_normal` of each, None left out of
    `normals`; `looked`: how many keyframes were tried), or None where under
    FLOOR_MIN_KEYFRAMES or a third of them agree within FLOOR_AGREE_DEG."""
    if len(normals) < FLOOR_MIN_KEYFRAMES:
        return None
    nw = np.asarray(normals, np.float64).reshape(-1, 3)
    close = math.cos(math.radians(FLOOR_AGREE_DEG))
    seed = int(np.argmax((nw @ nw.T > close).sum(axis=1)))  # the best-supported normal
    mean = nw[seed]
    agree = nw[:0]
    for _ in range(3):
        agree = nw[nw @ mean > close]
        mean = agree.mean(axis=0)
        mean /= np.linalg.norm(mean)
    if len(agree) < max(FLOOR_MIN_KEYFRAMES, looked / 3):
        return None
    how = f"the normal of the horizontal surfaces in {len(agree)} of {looked} {what}"
    return UpEstimate(mean, how, by="the depth images")


def _angle_deg(a: NDArray[np.float64], b: NDArray[np.float64], signed: bool) -> float:
    c = float(a @ b)
    return math.degrees(math.acos(max(-1.0, min(1.0, c if signed else abs(c)))))


def check_world_up(world_up: str, estimate: UpEstimate | None) -> str | None:
    """A warning when `world_up` (e.g. `+z`) lies more than UP_TOLERANCE_DEG from the estimate
    and another axis fits it better; None when they agree or nothing is known."""
    if estimate is None:
        return None
    configured = AXES[world_up]
    off = _angle_deg(configured, estimate.up, estimate.signed)
    best = min(AXES, key=lambda a: _angle_deg(AXES[a], estimate.up, estimate.signed))
    same_axis = best == world_up or (not estimate.signed and best[1] == world_up[1])
    if off <= UP_TOLERANCE_DEG or same_axis:
        return None  # agreed, or no axis fits better (a pitched camera, a tilted world)
    vec = ", ".join(f"{v:+.2f}" for v in estimate.up)
    fit = _angle_deg(AXES[best], estimate.up, estimate.signed)
    name = best if estimate.signed else f"+{best[1]} or -{best[1]}"
    unsure = "" if estimate.signed else "; the poses do not tell which way along it is up"
    return (
        f"world_up {world_up} is {off:.0f} degrees from the up {estimate.by} suggest, {name} "
        f"({fit:.0f} degrees off it: {estimate.how} is ({vec}) in the source's world), so the "
        f"frames would come out {off:.0f} degrees off level. Pass --world-up {name} "
        f"(world_up in a config){unsure}"
    )


def _steps(
    t_ns: NDArray[np.int64], span: NDArray[np.int64], position_m: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Horizontal speed (m/s; a gait's bob is no progress) and time step (s) between
    consecutive frames of one span."""
    same = span[1:] == span[:-1]
    dt = np.diff(t_ns).astype(np.float64)[same] / 1e9
    dist = np.linalg.norm(np.diff(position_m[:, :2], axis=0), axis=1)[same]
    ok = dt > 0
    return dist[ok] / dt[ok], dt[ok]


def _speed_warning(speed: NDArray[np.float64], dt: NDArray[np.float64]) -> str | None:
    moving = speed > MOVING_MPS
    if dt[moving].sum() < MIN_MOVING_S:
        return None
    med = float(np.median(speed[moving]))
    lo, hi = WALK_SPEED_MPS
    head = (
        f"the median walking speed (horizontal, while over {MOVING_MPS} m/s) is {med:.2f} m/s, "
        f"{'faster' if med > hi else 'slower'} than a walk ({lo:g}-{hi:g} m/s)"
    )
    ratio = med / TYPICAL_WALK_MPS
    if med > hi:
        if ratio > 300:
            return f"{head}, about {ratio:.0f}x a walk: positions in millimetres, not metres?"
        if ratio > 30:
            return f"{head}, about {ratio:.0f}x a walk: positions in centimetres, not metres?"
        return (
            f"{head}, {ratio:.1f}x a typical {TYPICAL_WALK_MPS} m/s: times too short (a wrong "
            "rate or frame period in the source), positions in another unit, or not a walk "
            "(running, a vehicle)?"
        )
    if med < lo:
        return (
            f"{head}: a handheld scan or a robot rather than a walk, times too long (a wrong "
            "rate), or positions in a larger unit than metres?"
        )
    return None


def _yaw_flips(
    t_ns: NDArray[np.int64], span: NDArray[np.int64], orientation_xyzw: NDArray[np.float64]
) -> str | None:
    fwd = Rotation.from_quat(orientation_xyzw).as_matrix()[:, :, 0]
    level = np.linalg.norm(fwd[:, :2], axis=1) >= LEVEL_HEADING
    yaw = np.arctan2(fwd[:, 1], fwd[:, 0])
    jump = np.degrees(np.abs(np.angle(np.exp(1j * np.diff(yaw)))))
    dt = np.diff(t_ns) / 1e9
    pair = (span[1:] == span[:-1]) & level[1:] & level[:-1] & (dt <= FLIP_MAX_STEP_S)
    flips = np.flatnonzero(pair & (jump > HEADING_FLIP_DEG))
    if flips.size == 0:
        return None
    worst = int(flips[np.argmax(jump[flips])])
    return (
        f"{flips.size} heading flip(s): the yaw jumps by more than {HEADING_FLIP_DEG:.0f} "
        f"degrees between consecutive frames (the largest {jump[worst]:.0f} degrees in "
        f"{dt[worst]:.2f} s, at {(t_ns[worst + 1] - t_ns[0]) / 1e9:.2f} s), faster than "
        "anyone turns: two pose sources mixed on one topic, a tracker that reset or "
        "relocalised, or orientations that are not the body's (a sensor's frame)?"
    )


def _still_warning(t_ns: NDArray[np.int64], position_m: NDArray[np.float64]) -> str | None:
    duration_s = (int(t_ns.max()) - int(t_ns.min())) / 1e9
    if duration_s < MIN_STILL_S:
        return None
    reach = float(np.linalg.norm(position_m - np.median(position_m, axis=0), axis=1).max())
    if reach >= STILL_M:
        return None
    return (
        f"the pose never moves: in {duration_s:.1f} s it stays within {reach:.3f} m of one "
        "place. A camera on a stand? --static-pose says so; if it was carried, the pose "
        "topic does not follow it (a stalled tracker, or another topic: --topic pose=TOPIC), "
        "or positions are in a larger unit than metres"
    )


def check_walk(
    t_ns: NDArray[np.int64],
    span: NDArray[np.int64],
    position_m: NDArray[np.float64],
    orientation_xyzw: NDArray[np.float64],
) -> list[str]:
    """Warnings where the frames are implausible for a walking person.

    t_ns: (N,) ns; span: (N,) int, frames of one gap-free stretch of one track share it;
    position_m: (N, 3) m and orientation_xyzw: (N, 4) of T_W_B in the Z-up world. Checks the
    median horizontal speed while moving (a walk is WALK_SPEED_MPS), heading flips (yaw jumping over
    HEADING_FLIP_DEG between frames at most FLIP_MAX_STEP_S apart), and a pose that never
    moves."""
    t = np.asarray(t_ns, np.int64)
    if t.size < 2:
        return []
    sp = np.asarray(span, np.int64)
    pos = np.asarray(position_m, np.float64)
    speed, dt = _steps(t, sp, pos)
    found = [
        _still_warning(t, pos),
        _speed_warning(speed, dt),
        _yaw_flips(t, sp, np.asarray(orientation_xyzw, np.float64)),
    ]
    return [w for w in found if w is not None]
