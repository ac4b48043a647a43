"""The ego frame E(t) (SPEC §1) and the 9-number state of SPEC §5.

E(t) has its origin at the body position at t, +Z up, +X the body's heading projected on the
horizontal plane: only yaw is removed, so roll and pitch stay in the data. A state is position
xyz (m) and the first two columns of the rotation matrix ("ortho6d", Zhou et al. 2019).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from egonav_data import ego_frame

__all__ = ["ego_frame", "ortho6d_to_rotation", "to_ego_states"]


def to_ego_states(
    position_m: NDArray[np.float64],
    orientation_xyzw: NDArray[np.float64],
    t_world_ego: NDArray[np.float64],
) -> NDArray[np.float64]:
    """(N, 9) states in E: positions (N, 3) and quaternions (N, 4) of T_W_B, T_W_E (4, 4)."""
    r_ew = t_world_ego[:3, :3].T
    pos = (position_m - t_world_ego[:3, 3]) @ r_ew.T
    rot = r_ew @ Rotation.from_quat(orientation_xyzw).as_matrix()
    return np.concatenate([pos, rot[:, :, 0], rot[:, :, 1]], axis=1)


def ortho6d_to_rotation(six: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 3, 3) rotations from (N, 6) first-two-columns, re-orthonormalised (Gram-Schmidt)."""
    a, b = six[:, :3], six[:, 3:6]
    x = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b - np.sum(x * b, axis=1, keepdims=True) * x
    y = b / np.linalg.norm(b, axis=1, keepdims=True)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=2)
