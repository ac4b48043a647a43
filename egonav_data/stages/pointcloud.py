"""Keyframes to coloured, labelled point clouds in the world frame, and voxel down-sampling."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError
from ..types import CameraIntrinsics


@dataclass(frozen=True)
class PointCloud:
    """points_m (N, 3) float64 in the world frame; rgb (N, 3) uint8; classes (N,) uint8."""

    points_m: NDArray[np.float64]
    rgb: NDArray[np.uint8]
    classes: NDArray[np.uint8]

    def __len__(self) -> int:
        return int(self.points_m.shape[0])

    def take(self, index: NDArray[np.int64] | NDArray[np.bool_]) -> PointCloud:
        return PointCloud(self.points_m[index], self.rgb[index], self.classes[index])

    @classmethod
    def concat(cls, clouds: list[PointCloud]) -> PointCloud:
        if not clouds:
            return cls(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0, np.uint8))
        return cls(
            np.concatenate([c.points_m for c in clouds]),
            np.concatenate([c.rgb for c in clouds]),
            np.concatenate([c.classes for c in clouds]),
        )


def backproject(
    depth_m: NDArray[np.float32],
    camera: CameraIntrinsics,
    t_world_camera: NDArray[np.float64],
    rgb: NDArray[np.uint8] | None = None,
    classes: NDArray[np.uint8] | None = None,
    max_depth_m: float = 10.0,
    stride: int = 1,
) -> PointCloud:
    """The valid pixels of a depth image (H, W) m as world points, with their colour (H, W, 3)
    and class (H, W) where given (black and class 7 where not). Pixel centres are at integer
    coordinates, as the ingest's camera models; `stride` takes every n-th row and column."""
    h, w = depth_m.shape
    v, u = np.mgrid[0:h:stride, 0:w:stride]
    z = depth_m[v, u].astype(np.float64)
    ok = (z > 0) & (z <= max_depth_m)
    u, v, z = u[ok], v[ok], z[ok]
    cam = np.stack([(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z], 1)
    pts = cam @ t_world_camera[:3, :3].T + t_world_camera[:3, 3]
    col = rgb[v, u] if rgb is not None else np.zeros((len(z), 3), np.uint8)
    cls = classes[v, u] if classes is not None else np.full(len(z), 7, np.uint8)
    return PointCloud(pts, np.asarray(col, np.uint8), np.asarray(cls, np.uint8))


_AXIS_BITS = 21  # a voxel key packs three cell indices of 21 bits


def voxel_keys(
    points_m: NDArray[np.float64], voxel_m: float, origin_m: NDArray[np.float64] | None = None
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Each point's voxel as one int64 key, and its squared distance (in voxels) from its
    voxel's centre. Cells count from `origin_m` (the world origin where None), at most
    2^20 a side: +-52 km at 5 cm voxels."""
    scaled = (points_m if origin_m is None else points_m - origin_m) / voxel_m
    cell = np.floor(scaled)
    off = scaled - cell - 0.5
    dist = np.einsum("ij,ij->i", off, off)
    half = 1 << (_AXIS_BITS - 1)
    if len(cell) and (cell.min() < -half or cell.max() >= half):
        far = float(np.abs(scaled).max() * voxel_m)
        raise ConfigError(
            f"points lie {far:.0f} m from the voxel grid's origin, more than {half} voxels of "
            f"{voxel_m} m; use a larger voxel or points nearer the origin"
        )
    c = cell.astype(np.int64) + half
    return (c[:, 0] << (2 * _AXIS_BITS)) | (c[:, 1] << _AXIS_BITS) | c[:, 2], dist


def voxel_select(
    points_m: NDArray[np.float64], voxel_m: float, origin_m: NDArray[np.float64] | None = None
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Which points a voxel grid of `voxel_m` keeps, one a voxel: the one nearest its voxel's
    centre (of exact ties, the first). Returns their indices, in the order of their voxel
    keys, and those keys (sorted, unique)."""
    if len(points_m) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    key, dist = voxel_keys(points_m, voxel_m, origin_m)
    order = np.argsort(key)
    k = key[order]
    d = dist[order]
    first = np.r_[True, k[1:] != k[:-1]]
    group = np.cumsum(first) - 1
    win = np.flatnonzero(d == np.minimum.reduceat(d, np.flatnonzero(first))[group])
    win = win[np.r_[True, group[win[1:]] != group[win[:-1]]]]
    return order[win], k[win]


def voxel_downsample(
    cloud: PointCloud, voxel_m: float, origin_m: NDArray[np.float64] | None = None
) -> PointCloud:
    """One point a voxel of `voxel_m` (0: every point): the one nearest the voxel's centre,
    a real sample, so colour and class stay those of a point that was seen."""
    if voxel_m <= 0:
        return cloud
    keep, _ = voxel_select(cloud.points_m, voxel_m, origin_m)
    return cloud.take(keep)
