"""Back-projection of keyframes and voxel down-sampling."""

from __future__ import annotations

import numpy as np

from egonav_data.stages.panorama import render_panorama
from egonav_data.stages.pointcloud import PointCloud, backproject, voxel_downsample
from egonav_data.types import CameraIntrinsics

CAM = CameraIntrinsics(50.0, 50.0, 31.5, 23.5, 64, 48)
# a camera 1.5 m up looking along world +X (optical z forward = world x)
T_WC = np.array(
    [[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 1.5], [0.0, 0.0, 0.0, 1.0]]
)


def test_a_wall_ahead_lands_where_it_is() -> None:
    depth = np.full((48, 64), 4.0, np.float32)  # a wall 4 m ahead, facing the camera
    depth[0, 0] = 0.0  # invalid
    depth[1, 1] = 12.0  # beyond 10 m
    labels = np.full((48, 64), 3, np.uint8)
    cloud = backproject(depth, CAM, T_WC, classes=labels)
    assert len(cloud) == 48 * 64 - 2
    np.testing.assert_allclose(cloud.points_m[:, 0], 4.0)
    # the principal point's ray hits straight ahead at the camera's height
    centre = np.argmin(np.abs(cloud.points_m[:, 1]) + np.abs(cloud.points_m[:, 2] - 1.5))
    np.testing.assert_allclose(cloud.points_m[centre], [4.0, 0.04, 1.54], atol=0.05)
    # image right (+u) is world -Y; image down (+v) is world -Z
    assert cloud.points_m[:, 1].min() < -2.4 and cloud.points_m[:, 2].min() < 0
    assert np.all(cloud.classes == 3)
    # seen from a body 1.5 m up at the origin, the wall fills the panorama around column 180
    pano = render_panorama(cloud.points_m - [0.0, 0.0, 1.5], cloud.rgb, cloud.classes)
    cols = np.nonzero(pano[3] != 255)[1]
    assert cols.min() > 140 and cols.max() < 220 and 180 in cols


def test_voxel_downsample_keeps_one_real_point_per_voxel() -> None:
    rng = np.random.default_rng(2)
    pts = rng.uniform(0, 1, (5000, 3))
    cloud = PointCloud(
        pts,
        rng.integers(0, 256, (5000, 3), dtype=np.uint8),
        rng.integers(0, 8, 5000, dtype=np.uint8),
    )
    down = voxel_downsample(cloud, 0.25)
    cells = np.floor(down.points_m / 0.25).astype(int)
    assert len(down) == 64 and len({tuple(c) for c in cells}) == 64
    # each kept point is one of the originals with its own colour and class
    index = {tuple(p): i for i, p in enumerate(pts)}
    for p, c, k in zip(down.points_m, down.rgb, down.classes, strict=True):
        i = index[tuple(p)]
        assert (cloud.rgb[i] == c).all() and cloud.classes[i] == k
    # and it is the one nearest its voxel's centre
    for cell, p in zip(cells, down.points_m, strict=True):
        members = pts[np.all(np.floor(pts / 0.25).astype(int) == cell, axis=1)]
        centre = (cell + 0.5) * 0.25
        assert np.isclose(
            np.linalg.norm(p - centre), np.linalg.norm(members - centre, axis=1).min()
        )
