"""The visual-memory panorama of SPEC §3.4: points in the ego frame to a (5, 180, 360) image.

Column u = floor((atan2(x, y) in degrees + 90 + 360) mod 360): straight ahead (+X) is column
180, left (+Y) column 90, behind column 0. Row v = floor(90 - elevation in degrees), clipped
to 0..179: up is row 0. The nearest point (3-D distance) wins each pixel. Channels R, G, B
(empty 0), D = floor(min(d, 10) / 10 * 255) (empty 255; a point at 10 m or more is 254, never
the empty code), S the class id (empty 7). As the reference pipeline.

The renderer is vectorised with no loop over points, in float32: a cloud holds its points as
float32 offsets from its own origin (float64), so that the move into the ego frame subtracts
the large numbers (origin minus body) once in float64 and the per-point work is float32 on
offsets of metres (errors of micrometres). The angles come from `_atan2_deg`, a polynomial of
numpy's vector arithmetic: numpy's own float32 arctan2 is vectorised only on CPUs with
AVX-512 and took 32 ns a value on an AVX2 one. Points go through in blocks that
stay in the CPU's cache; the z-buffer is one scatter-minimum of int64 keys (the float32
squared distance's bits, non-negative, above the point's index): the nearest point wins a
pixel and exact ties go to the lower index. Against a float64 renderer of the definition,
a point within about 1e-4 degrees of a pixel edge may land in the neighbouring pixel and two
points a few micrometres apart may swap: a tiny share of pixels (tests/test_panorama.py
bounds it at 0.1%), with depth codes within one.

`fill_holes` (used by the visual memory, not by `render_panorama`) fills an empty pixel
inside a surface from its neighbours; see its docstring.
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
_ATAN_DEG = tuple(
    np.float32(c * 180.0 / np.pi)
    for c in (
        0.999999335614597, -0.33329860857078575, 0.19946566100305815, -0.13908630696886468,
        0.09642198459045892, -0.05591232540965206, 0.021862948640572075, -0.004054562977136092,
    )
)  # fmt: skip
"""atan(t) = t P(t^2) in degrees, P's coefficients from the constant up: a least-squares fit
on [0, 1] at Chebyshev nodes, reweighted towards equal ripple; odd, so it holds on [-1, 1]
too, at most 1.5e-7 rad (9e-6 degrees) off in float32."""
_TINY = np.float32(1e-30)
_BLOCK = 32768  # points a block: its float32 buffers fit in a core's L2 cache
_NONE = np.iinfo(np.int64).max  # the z-buffer's empty key
_LOW = np.int64(0xFFFFFFFF)


@dataclass(frozen=True)
class RenderCloud:
    """Points ready to render: rows xyz (3, N) float32, offsets from `origin_m` (3,) float64
    in the cloud's frame; and channels (4, N + 1) uint8, the R, G, B and class of each point
    plus a last column for an empty pixel (0, 0, 0, 7)."""

    xyz: NDArray[np.float32]
    channels: NDArray[np.uint8]
    origin_m: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.xyz.shape[1])

    @property
    def points_m(self) -> NDArray[np.float64]:
        """(N, 3) float64 points in the cloud's frame."""
        return self.xyz.T.astype(np.float64) + self.origin_m

    @classmethod
    def from_arrays(
        cls,
        points: NDArray[np.floating],
        rgb: NDArray[np.uint8] | None = None,
        classes: NDArray[np.uint8] | None = None,
        origin_m: NDArray[np.floating] | None = None,
    ) -> RenderCloud:
        """From points (N, 3), colours (N, 3) (black where None) and classes (N,) (7), as
        offsets from `origin_m` (None: the frame's origin; give one near the points where
        they lie far from it, as the keyframe window does)."""
        p = np.asarray(points, np.float64).reshape(-1, 3)
        n = len(p)
        if not np.isfinite(p).all():
            raise ValueError("points must be finite; drop the NaN and infinite ones first")
        origin = np.zeros(3) if origin_m is None else np.asarray(origin_m, np.float64).reshape(3)
        ch = np.zeros((4, n + 1), np.uint8)
        if rgb is not None:
            ch[:3, :n] = np.asarray(rgb, np.uint8).T
        ch[3] = EMPTY_CLASS
        if classes is not None:
            ch[3, :n] = classes
        xyz = np.ascontiguousarray((p - origin).T, np.float32)
        return cls(xyz, ch, origin)


class Renderer:
    """Renders panoramas, reusing its buffers from one call to the next (one a thread)."""

    def __init__(self, block: int = _BLOCK) -> None:
        self._f = np.empty((7, block), np.float32)
        self._u = np.empty(block, np.int64)
        self._lin = np.empty(block, np.int64)
        self._flag = np.empty(block, bool)
        self._d2 = np.empty(block, np.float32)
        self._key = np.empty(0, np.int64)  # per point of the cloud, grown as needed
        self._all_lin = np.empty(0, np.int64)
        self._best = np.empty(PIXELS + COLS, np.int64)  # and a sink row for far points
        self.block = block

    def _pixels(
        self,
        xyz: NDArray[np.float32],
        t: NDArray[np.float64] | None,
        max_range_m: float | None,
        lin: NDArray[np.int64],
        d2: NDArray[np.float32],
    ) -> None:
        """Pixel index v * 360 + u of a block's points (offsets, already with the
        transform's translation folded in as t's last column) into `lin` (PIXELS.. where out
        of range) and their float32 squared distance from the target frame's origin into
        `d2`."""
        m = xyz.shape[1]
        x, y, z, h2, a, t1, t2 = (b[:m] for b in self._f)
        flag = self._flag[:m]
        _transform(xyz, t, (x, y, z), a)
        np.multiply(x, x, out=h2)
        np.multiply(y, y, out=a)
        h2 += a
        np.multiply(z, z, out=d2)
        d2 += h2
        # column: floor(deg + 90 + 360), in 270..630, less 360 where 360 or more
        # (masks by arithmetic, not numpy's masked ufuncs, which branch on every value)
        _atan2_deg(x, y, a, t1, t2, flag)
        a += np.float32(450.0)
        np.greater_equal(a, np.float32(COLS), out=flag)
        np.multiply(flag, np.float32(-COLS), out=t1)
        a += t1
        u = self._u[:m]
        u[:] = a  # in 0..359.99997, so the cast is the floor
        # row: floor(90 - elevation), elevation in -90..90, clipped to 0..179
        np.sqrt(h2, out=h2)
        _atan2_deg(z, h2, a, t1, t2, flag, x_positive=True)  # h2 is a square root
        np.subtract(np.float32(90.0), a, out=a)
        np.minimum(a, np.float32(ROWS - 1), out=a)
        if max_range_m is not None:  # out of range: to the sink row 180
            np.greater(d2, np.float32(max_range_m * max_range_m), out=flag)
            np.multiply(flag, np.float32(ROWS), out=t1)
            np.maximum(a, t1, out=a)  # rows are below ROWS
        lin[:] = a
        lin *= COLS
        lin += u

    def nearest(
        self,
        cloud: RenderCloud,
        t_target_cloud: NDArray[np.float64] | None = None,
        max_range_m: float | None = None,
    ) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Each pixel's nearest point (PIXELS,) (len(cloud) where none) and its distance
        (PIXELS,) m (inf where none), of a cloud seen from the target frame."""
        n = len(cloud)
        if n >= 1 << 31:
            raise ValueError(f"at most 2^31 points a render, got {n}")
        t = _folded(cloud.origin_m, t_target_cloud)
        if len(self._key) < n:
            self._key = np.empty(n, np.int64)
            self._all_lin = np.empty(n, np.int64)
        key, all_lin = self._key[:n], self._all_lin[:n]
        d2 = self._d2
        for s in range(0, n, self.block):
            e = min(n, s + self.block)
            m = e - s
            self._pixels(cloud.xyz[:, s:e], t, max_range_m, all_lin[s:e], d2[:m])
            k = key[s:e]
            k[:] = d2[:m].view(np.int32)  # non-negative floats: their bits sort as they do
            k <<= 32
            k += np.arange(s, e, dtype=np.int64)
        best = self._best
        best.fill(_NONE)
        np.minimum.at(best, all_lin, key)
        b = best[:PIXELS]
        filled = b != _NONE
        idx = np.where(filled, b & _LOW, n)
        bits = (b >> 32).astype(np.int32)
        dist = np.full(PIXELS, np.inf)
        dist[filled] = np.sqrt(bits[filled].view(np.float32).astype(np.float64))
        return idx, dist

    def render(
        self,
        cloud: RenderCloud,
        t_target_cloud: NDArray[np.float64] | None = None,
        max_range_m: float | None = None,
        out: NDArray[np.uint8] | None = None,
        fill: bool = False,
    ) -> NDArray[np.uint8]:
        """(5, 180, 360) uint8 of a cloud seen from the target (ego) frame: the transform
        (4, 4) takes the cloud's frame to it (None: the cloud is in it); points farther than
        `max_range_m` from its origin are left out (None: none are). Written into `out`
        (324,000 contiguous uint8) where given. `fill`: holes inside surfaces filled
        (`fill_holes`)."""
        n = len(cloud)
        idx, dist = self.nearest(cloud, t_target_cloud, max_range_m)
        code = np.full(PIXELS, EMPTY_DEPTH, np.uint8)
        filled = idx < n
        code[filled] = depth_code(dist[filled])
        if fill:
            fill_holes(code, idx)
        if out is None:
            out = np.empty((CHANNELS, PIXELS), np.uint8)
        else:
            out = out.reshape(CHANNELS, PIXELS)  # a view: fails rather than copies
        for c, ch in zip((0, 1, 2, 4), cloud.channels, strict=True):
            np.take(ch, idx, out=out[c])
        out[3] = code
        return out.reshape(CHANNELS, ROWS, COLS)


FILL_MIN_NEIGHBOURS = 7
"""An empty pixel is filled only where at least this many of its 8 neighbours are filled."""
FILL_MAX_SPAN = 2
"""... and their depth codes span at most this many codes (one surface, no silhouette)."""
_NEIGHBOURS = [(dv, du) for dv in (-1, 0, 1) for du in (-1, 0, 1) if (dv, du) != (0, 0)]
_DV = np.array([d[0] for d in _NEIGHBOURS])
_DU = np.array([d[1] for d in _NEIGHBOURS])


def fill_holes(code: NDArray[np.uint8], idx: NDArray[np.int64]) -> int:
    """Fills, in place, the under-sampling holes of a rendered panorama's depth codes
    (PIXELS,) and nearest points (PIXELS,): an empty pixel (code 255) with at least
    FILL_MIN_NEIGHBOURS of its 8 neighbours filled (columns wrap around, rows do not), whose
    codes span at most FILL_MAX_SPAN, takes the point and code of its nearest neighbour (the
    least code; of equal ones, the first in row order). One pass, from the unfilled image:
    a filled hole fills no other. An interpolation, not a measurement: such a pixel's depth
    is its neighbour's, within the surface's span. Returns the pixels filled."""
    c = code.reshape(ROWS, COLS)
    empty = c == EMPTY_DEPTH
    if not empty.any():
        return 0
    pad = np.full((ROWS + 2, COLS + 2), EMPTY_DEPTH, np.uint8)
    pad[1:-1, 1:-1] = c
    pad[1:-1, 0] = c[:, -1]
    pad[1:-1, -1] = c[:, 0]
    # over the 8 neighbours, by shifted views of the padding: how many are filled, their
    # least code (empty is 255) and their greatest filled code (empty counted as 0)
    count = np.zeros((ROWS, COLS), np.uint8)
    lo = np.full((ROWS, COLS), EMPTY_DEPTH, np.uint8)
    hi = np.zeros((ROWS, COLS), np.uint8)
    zeroed = np.where(pad == EMPTY_DEPTH, np.uint8(0), pad)
    for dv, du in _NEIGHBOURS:
        view = (slice(1 + dv, ROWS + 1 + dv), slice(1 + du, COLS + 1 + du))
        count += pad[view] != EMPTY_DEPTH
        np.minimum(lo, pad[view], out=lo)
        np.maximum(hi, zeroed[view], out=hi)
    ok = empty & (count >= FILL_MIN_NEIGHBOURS) & (hi.astype(np.int16) <= lo + FILL_MAX_SPAN)
    hole_v, hole_u = np.nonzero(ok)
    if len(hole_v) == 0:
        return 0
    nb = np.stack([pad[hole_v + 1 + dv, hole_u + 1 + du] for dv, du in _NEIGHBOURS])
    pick = nb.argmin(axis=0)  # the first of the least
    dv = _DV[pick]
    du = _DU[pick]
    src = (hole_v + dv) * COLS + (hole_u + du) % COLS
    dst = hole_v * COLS + hole_u
    code[dst] = code[src]
    idx[dst] = idx[src]
    return len(dst)


def _atan2_deg(
    y: NDArray[np.float32],
    x: NDArray[np.float32],
    out: NDArray[np.float32],
    t: NDArray[np.float32],
    s: NDArray[np.float32],
    flag: NDArray[np.bool_],
    x_positive: bool = False,
) -> None:
    """atan2(y, x) in degrees, -180..180, into `out` (float32; `t`, `s` and `flag` are scratch
    of the same size), within 2e-5 degrees of the exact angle (float32 spacing near 180 is
    1.5e-5), the signs of zeros as numpy's arctan2 takes them. `x_positive`: the caller
    vouches that no x has its sign bit set (a horizontal distance), and the left half-plane's
    reflection is skipped."""
    # the angle of (|x|, |y|) is 45 degrees plus atan(q), q = (|y| - |x|) / (|x| + |y|) in
    # -1..1: one polynomial with no branch for the octant (TINY: (0, 0) is q = -1, 0 degrees)
    np.abs(x, out=t)
    np.abs(y, out=s)
    np.subtract(s, t, out=out)
    out -= _TINY
    t += s
    t += _TINY
    np.divide(out, t, out=t)
    np.multiply(t, t, out=s)
    np.multiply(s, _ATAN_DEG[-1], out=out)
    for c in _ATAN_DEG[-2:0:-1]:
        out += c
        out *= s
    out += _ATAN_DEG[0]
    out *= t
    out += np.float32(45.0)
    if not x_positive:
        np.signbit(x, out=flag)  # the left half-plane: 180 less it
        _reflect(out, flag, np.float32(180.0), s)
    # y's sign onto the angle, now in 0..180, by its bits
    sign = s.view(np.int32)
    np.bitwise_and(y.view(np.int32), np.int32(-(2**31)), out=sign)
    np.bitwise_or(out.view(np.int32), sign, out=out.view(np.int32))


def _reflect(
    out: NDArray[np.float32], flag: NDArray[np.bool_], about: np.float32, tmp: NDArray[np.float32]
) -> None:
    """out = about - out where flag, in place, by arithmetic: numpy's masked ufuncs branch on
    every value and took 7x as long on a mask of random halves."""
    np.multiply(out, np.float32(-2.0), out=tmp)
    tmp += about
    np.multiply(tmp, flag, out=tmp)
    out += tmp


def _folded(
    origin: NDArray[np.float64], t: NDArray[np.float64] | None
) -> NDArray[np.float64] | None:
    """The transform of offsets from `origin`: t with its translation t(origin), in float64."""
    if t is None:
        if not origin.any():
            return None
        t = np.eye(4)
    t = np.array(t, np.float64)
    t[:3, 3] = t[:3, :3] @ origin + t[:3, 3]
    return t


def _transform(
    xyz: NDArray[np.float32],
    t: NDArray[np.float64] | None,
    out: tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]],
    tmp: NDArray[np.float32],
) -> None:
    """Points as rows (3, M) through the transform t (4, 4) (None: as they are) into `out`."""
    if t is None:
        t = np.eye(4)
    t32 = t.astype(np.float32)
    for o, row in zip(out, t32[:3], strict=True):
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
    cloud = RenderCloud.from_arrays(points_e)
    n = len(cloud)
    lin = np.empty(n, np.int64)
    d2 = np.empty(n, np.float32)
    t = _folded(cloud.origin_m, None)
    Renderer(block=max(n, 1))._pixels(cloud.xyz, t, None, lin, d2)
    return lin % COLS, lin // COLS, np.sqrt(d2.astype(np.float64))


def render_panorama(
    points_e: NDArray[np.floating], rgb: NDArray[np.uint8], classes: NDArray[np.uint8]
) -> NDArray[np.uint8]:
    """(5, 180, 360) uint8 from points (N, 3) m in the ego frame, colours (N, 3), classes (N,)."""
    return Renderer().render(RenderCloud.from_arrays(points_e, rgb, classes))


def depth_code(d_m: NDArray[np.floating]) -> NDArray[np.uint8]:
    """D = floor(min(d, 10) / 10 * 255) as uint8, at most 254: 255 is the empty code, so a
    point at 10 m or more (kept by a range of 10 m, or rendered with no range) is 254, as
    its R, G, B and class say that the pixel is filled."""
    code = np.floor(np.minimum(d_m, DEPTH_MAX_M) / DEPTH_MAX_M * 255.0)
    return np.minimum(code, EMPTY_DEPTH - 1).astype(np.uint8)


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
