"""tf chains with two moving edges: the slower edge is interpolated at the faster one's times,
as tf looks transforms up, and holding it past its samples is told."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from egonav_data.recording.decode import PoseSample
from egonav_data.recording.tf import TfTree

OMEGA = 0.5
"""rad/s: world -> odom turns about z at this rate (a localiser's slow correction)."""


def _tree(odom_from_s: float = 0.0) -> TfTree:
    """world -> odom at 2 Hz (turning, no translation), odom -> base at 50 Hz (1 m/s along
    odom's x), both over 10 s; world -> odom's samples start at `odom_from_s`."""
    tree = TfTree()
    for t in np.arange(odom_from_s, 10.0 + 1e-9, 0.5):
        q = Rotation.from_euler("z", OMEGA * t).as_quat()
        tree.add(PoseSample(round(t * 1e9), (0.0, 0.0, 0.0), tuple(q), "world", "odom"), False)
    for t in np.arange(0.0, 10.0 + 1e-9, 0.02):
        tree.add(PoseSample(round(t * 1e9), (t, 0.0, 0.0), (0, 0, 0, 1.0), "odom", "base"), False)
    return tree


def test_the_slow_edge_is_interpolated_at_the_fast_edges_times() -> None:
    """The truth is (t cos wt, t sin wt, 0), yaw wt. Holding world -> odom's last sample
    instead would be up to 0.25 rad off, 2.4 m at 9.9 s."""
    tree = _tree()
    tr = tree.track("world", "base")
    t = tr.t_ns / 1e9
    assert tr.t_ns.size == 501 and not tree.warnings
    want = np.stack([t * np.cos(OMEGA * t), t * np.sin(OMEGA * t), np.zeros_like(t)], axis=1)
    np.testing.assert_allclose(tr.position_m, want, atol=1e-9)
    yaw = Rotation.from_quat(tr.orientation_xyzw).as_euler("xyz")[:, 2]
    np.testing.assert_allclose(np.unwrap(yaw), OMEGA * t, atol=1e-9)


def test_holding_an_edge_past_its_samples_is_told() -> None:
    """world -> odom starts at 1 s: the 50 poses before it hold its first sample; the 45 of
    them more than 0.1 s before (HOLD_WARN_S) are told, with the edge and how far."""
    tree = _tree(odom_from_s=1.0)
    tr = tree.track("world", "base")
    (told,) = tree.warnings
    assert told.startswith("tf edge world -> odom: 45 pose(s) of the chain lie up to 1.00 s")
    assert "first or last sample is held" in told
    early = tr.t_ns < 1_000_000_000
    yaw = Rotation.from_quat(tr.orientation_xyzw[early]).as_euler("xyz")[:, 2]
    np.testing.assert_allclose(yaw, OMEGA * 1.0, atol=1e-9)  # held, not extrapolated
