"""Keyframe selection (SPEC §3.1): a new keyframe when the camera has turned or moved enough."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray


def rotation_angle_deg(r_a: NDArray[np.float64], r_b: NDArray[np.float64]) -> float:
    """The angle (deg) of the rotation taking (3, 3) r_a to r_b."""
    c = (float(np.trace(r_a.T @ r_b)) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def select_keyframes(
    t_world_camera: NDArray[np.float64],
    segment_id: NDArray[np.int32],
    has_images: NDArray[np.bool_],
    angle_deg: float,
    distance_m: float,
) -> tuple[NDArray[np.bool_], int]:
    """Which frames are keyframes, and how many candidates had no images to keep.

    t_world_camera: (N, 4, 4) camera poses of the frames; segment_id: (N,); has_images: (N,)
    whether colour and depth lie within tolerance of the frame. The first frame of every segment
    is a candidate (across a gap the camera may be anywhere), then any frame where the camera
    has turned more than `angle_deg` or moved more than `distance_m` since the last keyframe.
    A candidate without images passes the test on to the next frame.
    """
    n = t_world_camera.shape[0]
    is_kf = np.zeros(n, dtype=bool)
    skipped = 0
    last: NDArray[np.float64] | None = None
    last_segment = -1
    pending = False
    for i in range(n):
        if segment_id[i] != last_segment:
            last_segment = int(segment_id[i])
            last = None
            pending = False
        if last is None or pending:
            candidate = True
        else:
            moved = float(np.linalg.norm(t_world_camera[i, :3, 3] - last[:3, 3]))
            turned = rotation_angle_deg(last[:3, :3], t_world_camera[i, :3, :3])
            candidate = turned > angle_deg or moved > distance_m
        if not candidate:
            continue
        if has_images[i]:
            is_kf[i] = True
            last = t_world_camera[i]
            pending = False
        else:
            if not pending:
                skipped += 1
            pending = True
    return is_kf, skipped


def latest_keyframe_index(is_keyframe: NDArray[np.bool_]) -> NDArray[np.int32]:
    """(N,) the index of the latest keyframe at or before each frame; -1 before the first."""
    count = np.cumsum(is_keyframe.astype(np.int64)) - 1
    return count.astype(np.int32)
