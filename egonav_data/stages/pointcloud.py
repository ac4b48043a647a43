"""Keyframes to coloured, labelled point clouds in the world frame, and their thinning.

Two thinnings keep one real point a cell (the one nearest the cell's centre, so colour and
class stay those of a point that was seen): a metric voxel grid (`voxel_select`, for previews),
and the distance-banded grid of the visual memory (`Thinning`), whose cells are a fraction of
a panorama pixel (1 degree) at the least distance any frame can see the point from, so points
that a frame comes near keep their density and far ones are thinned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError
from ..types import CameraIntrinsics


@dataclass(frozen=True)
class PointCloud:
    """points_m (N, 3) float64 in the world frame (may be a transposed (3, N) array); rgb
    (N, 3) uint8; classes (N,) uint8."""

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
    d = depth_m[::stride, ::stride]
    ok = d > 0
    ok &= d <= max_depth_m
    at = np.flatnonzero(ok)
    v, u = np.divmod(at, d.shape[1])
    z = d.ravel()[at].astype(np.float64)
    if stride > 1:
        u *= stride
        v *= stride
    pixel = v * w + u
    x = ((np.arange(w) - camera.cx) / camera.fx)[u] * z
    y = ((np.arange(h) - camera.cy) / camera.fy)[v] * z
    # rows, not a matrix product: no BLAS threads for a 3x3 (a thread pool on a busy machine)
    pts = np.empty((3, len(z)))
    for row, r, t in zip(pts, t_world_camera[:3, :3], t_world_camera[:3, 3], strict=True):
        np.multiply(x, r[0], out=row)
        row += r[1] * y
        row += r[2] * z
        row += t
    col = rgb.reshape(-1, 3)[pixel] if rgb is not None else np.zeros((len(z), 3), np.uint8)
    cls = classes.ravel()[pixel] if classes is not None else np.full(len(z), 7, np.uint8)
    return PointCloud(pts.T, np.asarray(col, np.uint8), np.asarray(cls, np.uint8))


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
    return _one_a_key(*voxel_keys(points_m, voxel_m, origin_m))


def _one_a_key(
    key: NDArray[np.int64], dist: NDArray[np.float64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Of the points sharing a key, the one of least `dist` (of exact ties, the first): their
    indices, in key order, and the keys (sorted, unique)."""
    if len(key) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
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


def distance_to_box(
    points_m: NDArray[np.float64], lo_m: NDArray[np.float64], hi_m: NDArray[np.float64]
) -> NDArray[np.float64]:
    """(N,) m: each point's (N, 3) distance to the axis-aligned box lo..hi (3,) (0 inside); no
    more than its distance to any point of the box."""
    gap = np.maximum(lo_m - points_m, points_m - hi_m)
    np.maximum(gap, 0.0, out=gap)
    return np.sqrt(np.einsum("ij,ij->i", gap, gap))


NEAREST_BAND_M = 0.25
"""The lower distance of the nearest band: nearer points share its cells."""
BAND_RATIO = 2.0**0.5
"""From one distance band to the next, the lower distance grows by this factor."""
_BAND_BITS = 5  # 32 bands; a key packs the band and three cell indices of 19 bits
_CELL_BITS = (63 - _BAND_BITS) // 3


@dataclass(frozen=True)
class Thinning:
    """The visual memory's thinning: a point's band is set by `near_m`, the least distance
    from which any frame can see it, in bands [r, r * BAND_RATIO) from NEAREST_BAND_M up;
    the band's cells are `cell_deg` degrees of arc at its lower distance r (at most
    `max_cell_m`, 0: no cap), and each keeps one point. Seen from `near_m` or farther, a cell
    spans at most `cell_deg` * sqrt(3) degrees, and a kept point lies within its diagonal of
    those it stands for. `cell_deg` 0: every point is kept.

    Grids are anchored at `origin_m`; cell indices wrap at 2^19 a side, so two points share a
    key only in one cell or at least 2^19 cells (114 m at 0.05 degrees, 1.1 km at 0.5) apart,
    far more than a window spans."""

    cell_deg: float = 0.5
    max_cell_m: float = 0.05
    origin_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def cell_m(self, band: NDArray[np.int64]) -> NDArray[np.float64]:
        """Cell edge (m) of each band."""
        cell = np.radians(self.cell_deg) * NEAREST_BAND_M * BAND_RATIO ** band.astype(float)
        return np.minimum(cell, self.max_cell_m) if self.max_cell_m > 0 else cell

    def bands(self, near_m: NDArray[np.float64]) -> NDArray[np.int64]:
        """The band of each lower-bound distance (N,) m; bands whose cells the cap makes
        equal are one band."""
        ratio = np.maximum(near_m, NEAREST_BAND_M) / NEAREST_BAND_M
        band = np.floor(np.log(ratio) / np.log(BAND_RATIO)).astype(np.int64)
        top = (1 << _BAND_BITS) - 1
        if self.max_cell_m > 0:  # the first band whose cells reach the cap
            capped = self.max_cell_m / (np.radians(self.cell_deg) * NEAREST_BAND_M)
            top = min(top, max(0, math.ceil(math.log(capped) / math.log(BAND_RATIO))))
        return np.minimum(band, top)

    def select(
        self, points_m: NDArray[np.float64], near_m: NDArray[np.float64]
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Which points (N, 3) to keep, given each one's least distance `near_m` (N,) to
        any frame that renders it: their indices, in key order, and their keys (sorted,
        unique; empty where nothing is thinned)."""
        if self.cell_deg <= 0 or len(points_m) == 0:
            return np.arange(len(points_m)), np.zeros(0, np.int64)
        band = self.bands(near_m)
        scaled = (points_m - np.asarray(self.origin_m)) / self.cell_m(band)[:, None]
        cell = np.floor(scaled)
        off = scaled - cell - 0.5
        dist = np.einsum("ij,ij->i", off, off)
        c = cell.astype(np.int64) & ((1 << _CELL_BITS) - 1)
        key = (
            (band << (3 * _CELL_BITS))
            | (c[:, 0] << (2 * _CELL_BITS))
            | (c[:, 1] << _CELL_BITS)
            | c[:, 2]
        )
        return _one_a_key(key, dist)
