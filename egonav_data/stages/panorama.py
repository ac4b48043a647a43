"""The visual-memory panorama of SPEC §3.4: points in the ego frame to a (5, 180, 360) image.

Column u = floor((atan2(x, y) in degrees + 90 + 360) mod 360): straight ahead (+X) is column
180, left (+Y) column 90, behind column 0. Row v = floor(90 - elevation in degrees), clipped
to 0..179: up is row 0. The nearest point (3-D distance) wins each pixel. Channels R, G, B
(empty 0), D = floor(min(d, 10) / 10 * 255) (empty 255), S the class id (empty 7). As the
reference pipeline.

The renderer is vectorised with no loop over points: points go through in blocks that stay
in the CPU's cache, each block's pixels and squared distances computed into reused buffers;
a scatter-minimum of the distances per pixel, then of the indices of the points at exactly
that distance, picks each pixel's nearest point (ties to the lower index). All geometry is
float64.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

ROWS, COLS, CHANNELS = 180, 360, 5
PIXELS = ROWS * COLS
DEPTH_MAX_M = 10.0
EMPTY_CLASS = 7
EMPTY_DEPTH = 255
_DEG = 180.0 / np.pi
_BLOCK = 16384  # points a block: its dozen float64 buffers fit in a core's L2 cache
_WRAP = np.arange(720, dtype=np.int64) % COLS  # floor(az + 90 + 360) in 270..630 to its column


@dataclass(frozen=True)
class RenderCloud:
    """Points ready to render: coordinates as rows xyz (3, N) float64, and channels (4, N + 1)
    uint8, the R, G, B and class of each point plus a last column for an empty pixel
    (0, 0, 0, 7)."""

    xyz: NDArray[np.float64]
    channels: NDArray[np.uint8]

    def __len__(self) -> int:
        return int(self.xyz.shape[1])

    @classmethod
    def from_arrays(
        cls,
        points: NDArray[np.floating],
        rgb: NDArray[np.uint8] | None = None,
        classes: NDArray[np.uint8] | None = None,
    ) -> RenderCloud:
        """From points (N, 3), colours (N, 3) (black where None) and classes (N,) (7)."""
        p = np.asarray(points, np.float64).reshape(-1, 3)
        n = len(p)
        if not np.isfinite(p).all():
            raise ValueError("points must be finite; drop the NaN and infinite ones first")
        ch = np.zeros((4, n + 1), np.uint8)
        if rgb is not None:
            ch[:3, :n] = np.asarray(rgb, np.uint8).T
        ch[3] = EMPTY_CLASS
        if classes is not None:
            ch[3, :n] = classes
        return cls(np.ascontiguousarray(p.T), ch)


class Renderer:
    """Renders panoramas, reusing its buffers from one call to the next (one a thread)."""

    def __init__(self, block: int = _BLOCK) -> None:
        self._f = np.empty((5, block))
        self._u = np.empty(block, np.int64)
        self._mask = np.empty(block, bool)
        self._lin = np.empty(0, np.int64)  # per point of the cloud, grown as needed
        self._d2 = np.empty(0)
        self._best_d2 = np.empty(PIXELS + 1)
        self._best_i = np.empty(PIXELS + 1, np.int64)
        self.block = block

    def _pixels(
        self,
        xyz: NDArray[np.float64],
        t: NDArray[np.float64] | None,
        max_range_m: float | None,
        lin: NDArray[np.int64],
        d2: NDArray[np.float64],
    ) -> None:
        """Pixel index v * 360 + u of a block's points into `lin` (PIXELS where out of range)
        and their squared distance from the target frame's origin into `d2`."""
        m = xyz.shape[1]
        x, y, z, h2, a = (b[:m] for b in self._f)
        _transform(xyz, t, (x, y, z), a)
        np.multiply(x, x, out=h2)
        np.multiply(y, y, out=a)
        h2 += a
        np.multiply(z, z, out=d2)
        d2 += h2
        # column: floor((deg + 90) + 360), in 270..630, then mod 360 by table
        np.arctan2(x, y, out=a)
        a *= _DEG
        a += 90.0
        a += 360.0
        u = self._u[:m]
        u[:] = a  # positive, so the cast is the floor
        np.take(_WRAP, u, out=u)
        # row: floor(90 - elevation), elevation in -90..90, clipped to 0..179
        np.sqrt(h2, out=h2)
        np.arctan2(z, h2, out=a)
        a *= _DEG
        np.subtract(90.0, a, out=a)
        np.minimum(a, ROWS - 1, out=a)
        lin[:] = a
        lin *= COLS
        lin += u
        if max_range_m is not None:
            far = self._mask[:m]
            np.greater(d2, max_range_m * max_range_m, out=far)
            np.putmask(lin, far, PIXELS)

    def render(
        self,
        cloud: RenderCloud,
        t_target_cloud: NDArray[np.float64] | None = None,
        max_range_m: float | None = None,
        out: NDArray[np.uint8] | None = None,
    ) -> NDArray[np.uint8]:
        """(5, 180, 360) uint8 of a cloud seen from the target (ego) frame: the transform
        (4, 4) takes the cloud's frame to it (None: the cloud is in it); points farther than
        `max_range_m` from its origin are left out (None: none are). Written into `out`
        (324,000 contiguous uint8) where given.

        The z-buffer is exact: a scatter-minimum of the float64 squared distances per pixel,
        then, of the points at exactly that distance, the lowest index."""
        n = len(cloud)
        t = None if t_target_cloud is None else np.asarray(t_target_cloud, np.float64)
        if len(self._lin) < n:
            self._lin = np.empty(n, np.int64)
            self._d2 = np.empty(n)
        lin, d2 = self._lin[:n], self._d2[:n]
        for s in range(0, n, self.block):
            e = min(n, s + self.block)
            self._pixels(cloud.xyz[:, s:e], t, max_range_m, lin[s:e], d2[s:e])
        best_d2, best_i = self._best_d2, self._best_i
        best_d2.fill(np.inf)
        np.minimum.at(best_d2, lin, d2)
        nearest = np.flatnonzero(d2 == best_d2[lin])
        best_i.fill(n)  # no point: the channels' last column
        np.minimum.at(best_i, lin[nearest], nearest)
        idx = best_i[:PIXELS]
        if out is None:
            out = np.empty((CHANNELS, PIXELS), np.uint8)
        else:
            out = out.reshape(CHANNELS, PIXELS)  # a view: fails rather than copies
        for c, ch in zip((0, 1, 2, 4), cloud.channels, strict=True):
            np.take(ch, idx, out=out[c])
        filled = np.flatnonzero(idx < n)
        out[3] = EMPTY_DEPTH
        out[3, filled] = depth_code(np.sqrt(best_d2[filled]))
        return out.reshape(CHANNELS, ROWS, COLS)


def _transform(
    xyz: NDArray[np.float64],
    t: NDArray[np.float64] | None,
    out: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]],
    tmp: NDArray[np.float64],
) -> None:
    """Points as rows (3, M) through the transform t (4, 4) (None: as they are) into `out`."""
    if t is None:
        for o, row in zip(out, xyz, strict=True):
            o[:] = row
        return
    for o, row in zip(out, t[:3], strict=True):
        first = True
        for j in range(3):  # the ego frame turns about z alone: skip its zeros and ones
            if row[j] == 0.0:
                continue
            term = xyz[j] if row[j] == 1.0 else np.multiply(xyz[j], row[j], out=tmp)
            if first:
                np.add(term, row[3], out=o)
                first = False
            else:
                o += term
        if first:
            o.fill(row[3])


def pixel_of(
    points_e: NDArray[np.floating],
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Column u (N,), row v (N,) and 3-D distance d (N,) m of points (N, 3) in the ego frame,
    computed as the renderer computes them."""
    p = np.ascontiguousarray(np.asarray(points_e, np.float64).reshape(-1, 3).T)
    n = p.shape[1]
    lin = np.empty(n, np.int64)
    d2 = np.empty(n)
    Renderer(block=max(n, 1))._pixels(p, None, None, lin, d2)
    return lin % COLS, lin // COLS, np.sqrt(d2)


def render_panorama(
    points_e: NDArray[np.floating], rgb: NDArray[np.uint8], classes: NDArray[np.uint8]
) -> NDArray[np.uint8]:
    """(5, 180, 360) uint8 from points (N, 3) m in the ego frame, colours (N, 3), classes (N,)."""
    return Renderer().render(RenderCloud.from_arrays(points_e, rgb, classes))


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
