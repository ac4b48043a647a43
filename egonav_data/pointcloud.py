"""Keyframes to coloured, labelled point clouds in the world frame, and voxel down-sampling."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .types import CameraIntrinsics


@dataclass(frozen=True)
class PointCloud:
    """points_m (N, 3) float64 in the world frame; rgb (N, 3) uint8; classes (N,) uint8."""

    points_m: NDArray[np.float64]
    rgb: NDArray[np.uint8]
    classes: NDArray[np.uint8]

    def __len__(self) -> int:
        return int(self.points_m.shape[0])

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


def voxel_downsample(cloud: PointCloud, voxel_m: float) -> PointCloud:
    """One point a voxel of `voxel_m`: the one nearest the voxel's centre (a real sample, so
    colour and class stay those of a point that was seen)."""
    if len(cloud) == 0 or voxel_m <= 0:
        return cloud
    cell = np.floor(cloud.points_m / voxel_m).astype(np.int64)
    off = cloud.points_m / voxel_m - cell - 0.5
    dist = np.einsum("ij,ij->i", off, off)
    c = cell + (1 << 20)  # 21 bits an axis: +-10 km at 1 cm voxels
    key = (c[:, 0] << 42) | (c[:, 1] << 21) | c[:, 2]
    order = np.lexsort((dist, key))
    k = key[order]
    first = np.r_[True, k[1:] != k[:-1]]
    keep = np.sort(order[first])
    return PointCloud(cloud.points_m[keep], cloud.rgb[keep], cloud.classes[keep])
