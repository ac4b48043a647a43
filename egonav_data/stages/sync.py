"""Pose streams onto the 20 Hz state grid: cleaning, ordering, segments, interpolation."""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import median_filter
from scipy.spatial.transform import Rotation, Slerp

from ..types import DropCounts, PoseTrack

FUTURE_SPAN = 201
"""Samples around each (about 1 s at 200 Hz) whose median lead of stamp over log time is
the present's (`clean_track`)."""


def clean_track(
    t_ns: NDArray[np.int64],
    position_m: NDArray[np.float64],
    orientation_xyzw: NDArray[np.float64],
    reorder_window_ns: int,
    drops: DropCounts,
    log_ns: NDArray[np.int64] | None = None,
) -> PoseTrack:
    """Pose samples in the order the reader gives them (log-time order: readers put messages
    stored out of order back in time order) to a clean track, ordered by `t_ns`, which is
    the header stamp by default and may still run backwards where the log time does not.

    Drops (and counts in `drops`): non-finite or zero quaternions; a stamp from the future;
    samples that arrive more than `reorder_window_ns` behind the newest one seen (time
    running backwards); repeated stamps (the first is kept). Samples within the window are
    put back in order.

    A stamp from the future: more than `reorder_window_ns` ahead of the median of its ten
    neighbours (up to five in a row), and, where the samples' log times `log_ns` (N,) are
    given, also more than the window ahead of its own log time against the median lead of
    stamp over log time among the FUTURE_SPAN samples around it. The second test keeps the
    on-time samples among late ones (a transport that held some, interleaved with the rest:
    the late ones pull the neighbours' median back, but they lag their own log times); tf
    chains and folder formats have the first test alone."""
    t = np.asarray(t_ns, dtype=np.int64)
    pos = np.asarray(position_m, dtype=np.float64).reshape(-1, 3)
    quat = np.asarray(orientation_xyzw, dtype=np.float64).reshape(-1, 4)
    norm = np.linalg.norm(quat, axis=1)
    valid = (
        np.all(np.isfinite(pos), axis=1)
        & np.all(np.isfinite(quat), axis=1)
        & (norm > 1e-6)
        & np.isfinite(norm)
    )
    drops.invalid_pose += int((~valid).sum())
    t, pos, quat, norm = t[valid], pos[valid], quat[valid], norm[valid]
    if t.size > 1:
        # a lone stamp far in the future (its successor is far behind it) is an outlier, not
        # the new present: were it taken as the newest, everything after it would be dropped
        rel = (t - t.min()).astype(np.float64)
        ahead = rel > median_filter(rel, size=11, mode="nearest") + reorder_window_ns
        if log_ns is not None and ahead.any():  # and ahead of its own log time too
            lead = (t - np.asarray(log_ns, dtype=np.int64)[valid]).astype(np.float64)
            typical = median_filter(lead, size=min(FUTURE_SPAN, lead.size), mode="nearest")
            ahead &= lead > typical + reorder_window_ns
        drops.out_of_order += int(ahead.sum())
        t, pos, quat, norm = t[~ahead], pos[~ahead], quat[~ahead], norm[~ahead]
    if t.size:
        newest = np.maximum.accumulate(t)
        in_window = t >= newest - reorder_window_ns
        drops.out_of_order += int((~in_window).sum())
        t, pos, quat, norm = t[in_window], pos[in_window], quat[in_window], norm[in_window]
    order = np.argsort(t, kind="stable")
    t, pos, quat, norm = t[order], pos[order], quat[order], norm[order]
    if t.size:
        first = np.r_[True, t[1:] != t[:-1]]
        drops.duplicate += int((~first).sum())
        t, pos, quat, norm = t[first], pos[first], quat[first], norm[first]
    return PoseTrack(t, pos, quat / norm[:, None])


@dataclass(frozen=True)
class Grid:
    """The state on the grid. Arrays of length N (frames), in the world frame W.

    t_ns (N,) int64; segment_id (N,) int32; position_m (N, 3); orientation_xyzw (N, 4);
    velocity_mps (N, 3); angular_velocity_radps (N, 3). `gaps`: pauses that split the stream.
    """

    t_ns: NDArray[np.int64]
    segment_id: NDArray[np.int32]
    position_m: NDArray[np.float64]
    orientation_xyzw: NDArray[np.float64]
    velocity_mps: NDArray[np.float64]
    angular_velocity_radps: NDArray[np.float64]
    segments: int
    gaps: int

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


def empty_grid() -> Grid:
    z3 = np.zeros((0, 3))
    return Grid(np.zeros(0, np.int64), np.zeros(0, np.int32), z3, np.zeros((0, 4)), z3, z3, 0, 0)


def to_grid(track: PoseTrack, step_ns: int, max_gap_ns: int, first_segment: int = 0) -> Grid:
    """Interpolate onto grid times that are multiples of `step_ns` (linear / slerp).

    A pause longer than `max_gap_ns` ends a segment; no frame is made inside it. A segment
    too short to hold a grid time gives no frame.
    """
    if len(track) == 0:
        return empty_grid()
    t = track.t_ns
    breaks = np.flatnonzero(np.diff(t) > max_gap_ns) + 1
    bounds = np.r_[0, breaks, t.size]
    parts: list[tuple[NDArray[np.int64], NDArray[np.float64], Rotation]] = []
    for a, b in itertools.pairwise(bounds):
        ts = t[a:b]
        g0 = -(-int(ts[0]) // step_ns) * step_ns
        g = np.arange(g0, int(ts[-1]) + 1, step_ns, dtype=np.int64)
        if g.size == 0:
            continue
        rel = (ts - ts[0]).astype(np.float64)
        grel = (g - ts[0]).astype(np.float64)
        pos = np.stack([np.interp(grel, rel, track.position_m[a:b, k]) for k in range(3)], 1)
        rots = Rotation.from_quat(track.orientation_xyzw[a:b])
        rot = (
            Slerp(rel, rots)(grel)
            if ts.size > 1
            else Rotation.from_quat(np.repeat(track.orientation_xyzw[a : a + 1], g.size, axis=0))
        )
        parts.append((g, pos, rot))
    if not parts:
        return empty_grid()
    dt = step_ns * 1e-9
    seg, vel, ang = [], [], []
    for i, (g, pos, rot) in enumerate(parts):
        seg.append(np.full(g.size, first_segment + i, np.int32))
        vel.append(np.gradient(pos, dt, axis=0) if g.size > 1 else np.zeros((g.size, 3)))
        ang.append(_angular_velocity(rot, dt))
    return Grid(
        t_ns=np.concatenate([p[0] for p in parts]),
        segment_id=np.concatenate(seg),
        position_m=np.concatenate([p[1] for p in parts]),
        orientation_xyzw=np.concatenate([p[2].as_quat() for p in parts]),
        velocity_mps=np.concatenate(vel),
        angular_velocity_radps=np.concatenate(ang),
        segments=len(parts),
        gaps=len(bounds) - 2,
    )


def _angular_velocity(rot: Rotation, dt: float) -> NDArray[np.float64]:
    """World-frame angular velocity (rad/s): central differences, one-sided at the ends."""
    n = len(rot)
    if n < 2:
        return np.zeros((n, 3))
    out = np.zeros((n, 3))
    if n > 2:
        out[1:-1] = (rot[2:] * rot[:-2].inv()).as_rotvec() / (2 * dt)
    out[0] = (rot[1] * rot[0].inv()).as_rotvec() / dt
    out[-1] = (rot[n - 1] * rot[n - 2].inv()).as_rotvec() / dt
    return out


def segment_around(track: PoseTrack, t_ns: int, max_gap_ns: int) -> PoseTrack:
    """The samples of the gap-free stretch of `track` that holds (or is nearest) `t_ns`."""
    t = track.t_ns
    breaks = np.r_[0, np.flatnonzero(np.diff(t) > max_gap_ns) + 1, t.size]
    i = int(np.clip(np.searchsorted(t, t_ns, side="right") - 1, 0, t.size - 1))
    k = int(np.searchsorted(breaks, i, side="right") - 1)
    a, b = int(breaks[k]), int(breaks[k + 1])
    return PoseTrack(t[a:b], track.position_m[a:b], track.orientation_xyzw[a:b])


def interpolate_pose(
    track: PoseTrack, t_ns: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """T_W_B at one time inside the track: (3,) position and (4,) quaternion."""
    t = track.t_ns
    i = int(np.clip(np.searchsorted(t, t_ns), 1, t.size - 1)) if t.size > 1 else 0
    if t.size == 1:
        return track.position_m[0].copy(), track.orientation_xyzw[0].copy()
    a, b = i - 1, i
    w = float(np.clip((t_ns - t[a]) / max(t[b] - t[a], 1), 0.0, 1.0))
    pos = (1 - w) * track.position_m[a] + w * track.position_m[b]
    rot = Slerp([0.0, 1.0], Rotation.from_quat(track.orientation_xyzw[[a, b]]))([w])
    return pos, rot.as_quat()[0]


def span_ids(
    segment_id: NDArray[np.integer[Any]], track_id: NDArray[np.integer[Any]] | None = None
) -> NDArray[np.int64]:
    """Each frame's span, numbered from 0: a run of consecutive frames of one track and one
    segment (frames lie by track, then time). Nothing that looks back or ahead in time (the
    visual memory's keyframe window, the model's windows) may reach across a span: a tracking
    gap can move the world, and another track is another person."""
    seg = np.asarray(segment_id, np.int64)
    if len(seg) == 0:
        return np.zeros(0, np.int64)
    track = np.zeros_like(seg) if track_id is None else np.asarray(track_id, np.int64)
    new = np.r_[True, (seg[1:] != seg[:-1]) | (track[1:] != track[:-1])]
    return np.cumsum(new) - 1
