"""Pose streams onto the grid: ordering, drops, segments, interpolation, velocities."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from egonav_data.stages.sync import clean_track, interpolate_pose, to_grid
from egonav_data.types import DropCounts, PoseTrack

MS = 1_000_000


def _track(t_ms: np.ndarray, yaw_rate: float = 0.0, speed: float = 1.0) -> PoseTrack:
    t = np.asarray(t_ms, dtype=np.int64) * MS
    s = t / 1e9
    pos = np.stack([speed * s, np.zeros_like(s), np.ones_like(s)], axis=1)
    quat = Rotation.from_euler("z", (yaw_rate * s)[:, None]).as_quat()
    return PoseTrack(t, pos, quat)


def test_clean_track_drops_and_counts_each_kind() -> None:
    t = np.array([0, 10, 5, 20, 20, 30, -3000, 40], dtype=np.int64) * MS
    pos = np.zeros((8, 3))
    pos[1, 0] = np.nan
    quat = np.tile([0.0, 0.0, 0.0, 2.0], (8, 1))  # not unit: normalised
    quat[5] = 0.0
    drops = DropCounts()
    tr = clean_track(t, pos, quat, reorder_window_ns=100 * MS, drops=drops)
    assert drops.invalid_pose == 2  # NaN position, zero quaternion
    assert drops.out_of_order == 1  # 3 s back: beyond the window
    assert drops.duplicate == 1  # the stamp 20 twice: the first kept
    np.testing.assert_array_equal(tr.t_ns, np.array([0, 5, 20, 40]) * MS)
    np.testing.assert_allclose(np.linalg.norm(tr.orientation_xyzw, axis=1), 1.0)


def test_grid_is_20hz_aligned_and_interpolates_linearly_and_by_slerp() -> None:
    tr = _track(np.arange(3, 2004, 5), yaw_rate=0.5)  # 200 Hz from 3 ms to 2003 ms
    g = to_grid(tr, 50 * MS, 250 * MS)
    assert g.t_ns[0] == 50 * MS and g.t_ns[-1] == 2000 * MS
    assert np.all(np.diff(g.t_ns) == 50 * MS)
    np.testing.assert_allclose(g.position_m[:, 0], g.t_ns / 1e9, atol=1e-12)
    yaw = Rotation.from_quat(g.orientation_xyzw).as_euler("xyz")[:, 2]
    np.testing.assert_allclose(yaw, 0.5 * g.t_ns / 1e9, atol=1e-9)
    np.testing.assert_allclose(g.velocity_mps[:, 0], 1.0, atol=1e-9)
    np.testing.assert_allclose(g.angular_velocity_radps[:, 2], 0.5, atol=1e-6)
    assert g.segments == 1 and g.gaps == 0


def test_gap_ends_a_segment_and_is_never_interpolated_across() -> None:
    t = np.r_[np.arange(0, 1001, 5), np.arange(1400, 2401, 5)]  # a 0.4 s pause
    g = to_grid(_track(t), 50 * MS, 250 * MS)
    assert g.segments == 2 and g.gaps == 1
    inside_gap = (g.t_ns > 1000 * MS) & (g.t_ns < 1400 * MS)
    assert not inside_gap.any()
    assert set(np.unique(g.segment_id)) == {0, 1}
    # a pause of 0.2 s is not a gap
    t2 = np.r_[np.arange(0, 1001, 5), np.arange(1200, 2001, 5)]
    assert to_grid(_track(t2), 50 * MS, 250 * MS).segments == 1


def test_segment_shorter_than_a_step_gives_no_frame() -> None:
    t = np.r_[np.arange(0, 1001, 5), [1310, 1320]]  # a 10 ms island after a gap
    g = to_grid(_track(t), 50 * MS, 250 * MS)
    assert g.segments == 1 and g.gaps == 1
    assert g.t_ns[-1] == 1000 * MS


def test_interpolate_pose_between_samples() -> None:
    tr = _track(np.array([0, 100]), yaw_rate=1.0)
    pos, quat = interpolate_pose(tr, 25 * MS)
    assert pos[0] == pytest.approx(0.025)
    assert Rotation.from_quat(quat).as_euler("xyz")[2] == pytest.approx(0.025)


def test_a_lone_stamp_from_the_future_does_not_drop_the_rest() -> None:
    t = np.arange(0, 3000, 10, dtype=np.int64) * MS
    t[100] += 3600 * 1000 * MS  # one header an hour ahead
    drops = DropCounts()
    tr = clean_track(
        t, np.zeros((t.size, 3)), np.tile([0, 0, 0, 1.0], (t.size, 1)), 500 * MS, drops
    )
    assert drops.out_of_order == 1 and len(tr) == t.size - 1
    # a sample that goes back 2 s is the one dropped, not its predecessor
    t2 = np.arange(0, 3000, 10, dtype=np.int64) * MS
    t2[150] -= 2000 * MS
    drops2 = DropCounts()
    tr2 = clean_track(
        t2, np.zeros((t2.size, 3)), np.tile([0, 0, 0, 1.0], (t2.size, 1)), 500 * MS, drops2
    )
    assert drops2.out_of_order == 1 and 1490 * MS in tr2.t_ns.tolist()
