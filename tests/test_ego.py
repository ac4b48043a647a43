"""The ego frame and ortho6d states (SPEC §1, §5)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from egonav_model.ego import ego_frame, ortho6d_to_rotation, to_ego_states


def test_ego_frame_removes_yaw_only() -> None:
    r = Rotation.from_euler("ZYX", [90, 10, 5], degrees=True)  # yaw 90, pitch 10, roll 5
    p = np.array([1.0, 2.0, 1.3])
    t_we = ego_frame(p, r.as_quat())
    np.testing.assert_allclose(t_we[:3, 3], p)
    np.testing.assert_allclose(t_we[:3, 2], [0, 0, 1], atol=1e-12)  # +Z up
    np.testing.assert_allclose(t_we[:3, 0], [0, 1, 0], atol=1e-12)  # heading: world +Y
    states = to_ego_states(np.array([p, p + [0, 1, 0]]), np.array([r.as_quat()] * 2), t_we)
    np.testing.assert_allclose(states[0, :3], 0, atol=1e-12)
    np.testing.assert_allclose(states[1, :3], [1, 0, 0], atol=1e-12)  # 1 m ahead
    rot = ortho6d_to_rotation(states[:, 3:])
    pitch_roll = Rotation.from_matrix(rot[0]).as_euler("ZYX", degrees=True)
    np.testing.assert_allclose(pitch_roll, [0, 10, 5], atol=1e-9)  # roll and pitch stay


def test_ortho6d_round_trip_and_reorthonormalisation() -> None:
    rots = Rotation.random(20, random_state=1).as_matrix()
    six = np.concatenate([rots[:, :, 0], rots[:, :, 1]], axis=1)
    np.testing.assert_allclose(ortho6d_to_rotation(six), rots, atol=1e-12)
    noisy = ortho6d_to_rotation(six * 3 + 0.01)
    np.testing.assert_allclose(
        noisy @ np.swapaxes(noisy, 1, 2), np.tile(np.eye(3), (20, 1, 1)), atol=1e-12
    )
