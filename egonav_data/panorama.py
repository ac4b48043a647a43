"""The visual-memory panorama of SPEC §3.4: points in the ego frame to a (5, 180, 360) image.

Column u = floor((atan2(x, y) in degrees + 90 + 360) mod 360): straight ahead (+X) is column
180, left (+Y) column 90, behind column 0. Row v = floor(90 - elevation in degrees), clipped
to 0..179: up is row 0. The nearest point (3-D distance) wins each pixel. Channels R, G, B
(empty 0), D = floor(min(d, 10) / 10 * 255) (empty 255), S the class id (empty 7). As the
reference pipeline.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

ROWS, COLS, CHANNELS = 180, 360, 5
DEPTH_MAX_M = 10.0
EMPTY_CLASS = 7
EMPTY_DEPTH = 255
_DIST_SCALE = 1e5  # 10 micrometre steps of distance in the z-buffer key
_INDEX_BITS = 23  # up to 8.4 million points a panorama


def pixel_of(
    points_e: NDArray[np.floating],
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Column u (N,), row v (N,) and 3-D distance d (N,) m of points (N, 3) in the ego frame."""
    p = np.asarray(points_e, dtype=np.float64)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    az = np.arctan2(x, y) * (180.0 / np.pi) + 450.0  # +90 + 360, then mod 360
    u = np.floor(az - 360.0 * np.floor(az / 360.0)).astype(np.int64)
    u = np.minimum(u, COLS - 1)  # the mod can round up to exactly 360.0
    horiz2 = x * x + y * y
    elev = np.arctan2(z, np.sqrt(horiz2)) * (180.0 / np.pi)
    v = np.clip(np.floor(90.0 - elev), 0, ROWS - 1).astype(np.int64)
    return u, v, np.sqrt(horiz2 + z * z)


def render_panorama(
    points_e: NDArray[np.floating], rgb: NDArray[np.uint8], classes: NDArray[np.uint8]
) -> NDArray[np.uint8]:
    """(5, 180, 360) uint8 from points (N, 3) m in the ego frame, colours (N, 3), classes (N,).

    A z-buffer without a loop over points: each point's key is its distance (10 um steps) with
    its index in the low bits; a scatter-minimum of the keys per pixel picks the nearest point
    (ties to the lower index), whose colour and class fill the pixel.
    """
    out = np.empty((CHANNELS, ROWS, COLS), np.uint8)
    out[:3] = 0
    out[3] = EMPTY_DEPTH
    out[4] = EMPTY_CLASS
    n = int(np.asarray(points_e).shape[0])
    if n == 0:
        return out
    if n >= 1 << _INDEX_BITS:
        raise ValueError(f"{n} points are more than a panorama takes ({1 << _INDEX_BITS})")
    u, v, d = pixel_of(points_e)
    lin = v * COLS + u
    key = (np.round(d * _DIST_SCALE).astype(np.int64) << _INDEX_BITS) | np.arange(n)
    best = np.full(ROWS * COLS, np.iinfo(np.int64).max, np.int64)
    np.minimum.at(best, lin, key)
    filled = np.flatnonzero(best != np.iinfo(np.int64).max)
    idx = best[filled] & ((1 << _INDEX_BITS) - 1)
    flat = out.reshape(CHANNELS, -1)
    flat[:3, filled] = np.asarray(rgb, np.uint8)[idx].T
    flat[3, filled] = depth_code(d[idx])
    flat[4, filled] = np.asarray(classes, np.uint8)[idx]
    return out


def depth_code(d_m: NDArray[np.floating]) -> NDArray[np.uint8]:
    """D = floor(min(d, 10) / 10 * 255) as uint8."""
    return np.floor(np.minimum(d_m, DEPTH_MAX_M) / DEPTH_MAX_M * 255.0).astype(np.uint8)


def pixel_directions() -> NDArray[np.float64]:
    """(180, 360, 3) unit vectors in the ego frame through each pixel's centre."""
    v, u = np.meshgrid(np.arange(ROWS) + 0.5, np.arange(COLS) + 0.5, indexing="ij")
    elev = np.radians(90.0 - v)
    # inverse of u = atan2(x, y) + 90 (degrees): azimuth from +Y toward +X
    az = np.radians(u - 90.0)
    horiz = np.cos(elev)
    return np.stack([horiz * np.sin(az), horiz * np.cos(az), np.sin(elev)], axis=-1)


def reproject(
    panorama: NDArray[np.uint8],
) -> tuple[NDArray[np.float64], NDArray[np.uint8], NDArray[np.uint8]]:
    """Points (M, 3) in the ego frame, colours (M, 3) and classes (M,) of a panorama's filled
    pixels: each pixel's centre direction times its decoded depth (the bin's middle)."""
    pano = np.asarray(panorama)
    if pano.shape != (CHANNELS, ROWS, COLS):
        raise ValueError(f"a panorama is (5, 180, 360), got {pano.shape}")
    filled = pano[3] != EMPTY_DEPTH
    d = (pano[3][filled].astype(np.float64) + 0.5) / 255.0 * DEPTH_MAX_M
    pts = pixel_directions()[filled] * d[:, None]
    return pts, pano[:3][:, filled].T.copy(), pano[4][filled].copy()
