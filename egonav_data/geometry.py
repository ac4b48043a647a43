"""Rigid transforms: 4x4 matrices from positions and quaternions, the world-up rotation."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

_UP_TO_Z = {
    "+z": np.eye(3),
    "-z": np.diag([1.0, -1.0, -1.0]),
    "+y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    "-y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
    "+x": np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]),
    "-x": np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]),
}


def world_up_rotation(axis: str) -> NDArray[np.float64]:
    """(3, 3) proper rotation taking the source world's `axis` (e.g. `-y`) to +Z."""
    return _UP_TO_Z[axis].copy()


def matrix(
    position_m: NDArray[np.float64], orientation_xyzw: NDArray[np.float64]
) -> NDArray[np.float64]:
    """(..., 4, 4) transforms from (..., 3) positions and (..., 4) quaternions."""
    pos = np.asarray(position_m, dtype=np.float64)
    rot = Rotation.from_quat(np.asarray(orientation_xyzw, dtype=np.float64).reshape(-1, 4))
    out = np.zeros((*pos.shape[:-1], 4, 4))
    out[..., :3, :3] = rot.as_matrix().reshape(*pos.shape[:-1], 3, 3)
    out[..., :3, 3] = pos
    out[..., 3, 3] = 1.0
    return out


def split(t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(..., 4, 4) transforms to (..., 3) positions and (..., 4) xyzw quaternions."""
    rot = Rotation.from_matrix(t[..., :3, :3].reshape(-1, 3, 3))
    return t[..., :3, 3].copy(), rot.as_quat().reshape(*t.shape[:-2], 4)


def invert(t: NDArray[np.float64]) -> NDArray[np.float64]:
    out = np.zeros_like(t)
    r_t = np.swapaxes(t[..., :3, :3], -1, -2)
    out[..., :3, :3] = r_t
    out[..., :3, 3] = -(r_t @ t[..., :3, 3:4])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def ego_frame(
    position_m: NDArray[np.float64], orientation_xyzw: NDArray[np.float64]
) -> NDArray[np.float64]:
    """T_W_E (4, 4) of the ego frame E(t) of one body pose (SPEC §1): origin at the body,
    +Z up, +X the body's heading projected on the horizontal plane (only yaw is removed)."""
    fwd = Rotation.from_quat(orientation_xyzw).as_matrix()[:, 0]
    yaw = float(np.arctan2(fwd[1], fwd[0]))
    c, s = np.cos(yaw), np.sin(yaw)
    t = np.eye(4)
    t[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    t[:3, 3] = position_m
    return t
