"""The panorama of SPEC §3.4: conventions, z-buffer against brute force, re-projection."""

from __future__ import annotations

import numpy as np
import pytest

from egonav_data.stages.panorama import (
    COLS,
    ROWS,
    RenderCloud,
    Renderer,
    _atan2_deg,
    depth_code,
    fill_holes,
    pixel_directions,
    pixel_of,
    render_panorama,
    reproject,
)


def _one(point: list[float], cls: int = 3) -> np.ndarray:
    return render_panorama(
        np.array([point]), np.array([[10, 20, 30]], np.uint8), np.array([cls], np.uint8)
    )


def test_conventions_ahead_left_behind_up_and_depth_code() -> None:
    u, v, d = pixel_of(
        np.array(
            [
                [2.0, 0.0, 0.0],
                [0.0, 3.0, 0.0],
                [-1.0, 0.0, 0.0],
                [0.0, -1.0, 0.0],
                [0.0, 0.0, 5.0],
                [1.0, 0.0, -1.0],
            ]
        )
    )
    assert u[:4].tolist() == [180, 90, 0, 270]
    assert v[4] == 0 and v[5] == 135  # up is row 0; 45 degrees down
    assert v[0] == 90  # the horizon
    np.testing.assert_allclose(d[:3], [2.0, 3.0, 1.0])
    p = _one([4.0, 0.0, 0.0])
    assert p.shape == (5, 180, 360) and p.dtype == np.uint8
    assert p[:, 90, 180].tolist() == [10, 20, 30, int(4.0 / 10 * 255), 3]
    empty = np.ones((180, 360), bool)
    empty[90, 180] = False
    assert np.all(p[3][empty] == 255) and np.all(p[4][empty] == 7) and np.all(p[0][empty] == 0)
    far = _one([20.0, 0.0, 0.0])  # beyond 10 m: coded as 10 m, and never as empty
    assert far[:, 90, 180].tolist() == [10, 20, 30, 254, 3]


def test_a_point_at_the_range_limit_is_filled_in_every_channel() -> None:
    """At exactly 10 m (kept by a 10 m range) and beyond: D is 254, not the empty 255, as
    R, G, B and the class say the pixel is filled; just past the range (10 µm, which the
    float32 squared distance resolves): empty throughout."""
    pts = np.array([[10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, -10.0], [0.0, -10.00001, 0]])
    cloud = RenderCloud.from_arrays(pts, np.full((4, 3), 9, np.uint8), np.full(4, 2, np.uint8))
    pano = Renderer().render(cloud, max_range_m=10.0)
    for v, u in ((90, 180), (90, 90), (179, 90)):
        assert pano[:, v, u].tolist() == [9, 9, 9, 254, 2], (v, u)
    assert pano[:, 90, 270].tolist() == [0, 0, 0, 255, 7]
    filled = pano[3] != 255
    assert np.array_equal(filled, pano[4] != 7) and np.array_equal(filled, pano[0] != 0)
    np.testing.assert_array_equal(depth_code(np.array([9.99, 10.0, 10.5, 1e9])), [254] * 4)


def test_a_wall_at_a_known_distance_and_bearing() -> None:
    # a wall 3 m to the left (+Y), 2 m long, 1 m above to 1 m below the eye
    xs, zs = np.meshgrid(np.linspace(-1, 1, 201), np.linspace(-1, 1, 201))
    pts = np.stack([xs.ravel(), np.full(xs.size, 3.0), zs.ravel()], 1)
    pano = render_panorama(pts, np.zeros((len(pts), 3), np.uint8), np.full(len(pts), 3, np.uint8))
    filled = pano[3] != 255
    rows, cols = np.nonzero(filled)
    # bearing: columns around 90 (left), +-atan(1/3) = 18.4 degrees
    assert cols.min() == 90 - 19 and cols.max() == 90 + 18
    assert rows.min() == 90 - 19 and rows.max() == 90 + 18
    # distance: the nearest pixel (straight left) codes 3 m
    assert pano[3, 90, 90] == int(3.0 / 10 * 255)


def test_floor_lies_in_the_bottom_half() -> None:
    g = np.stack(np.meshgrid(np.linspace(-8, 8, 81), np.linspace(-8, 8, 81)), -1).reshape(-1, 2)
    pts = np.column_stack([g, np.full(len(g), -1.3)])
    pano = render_panorama(pts, np.zeros((len(pts), 3), np.uint8), np.zeros(len(pts), np.uint8))
    rows = np.nonzero(pano[3] != 255)[0]
    assert rows.min() >= 90 and rows.max() < 180


@pytest.mark.parametrize("seed", range(3))
def test_equals_a_brute_force_renderer_pixel_for_pixel(seed: int) -> None:
    """The float32 renderer against the definition in float64, one point at a time: equal
    but for pixels whose winner lies within float32 rounding (about 1e-4 degrees) of a pixel
    edge, at most 0.1% of the filled pixels, and there the depth code within one."""
    rng = np.random.default_rng(seed)
    n = 3000
    pts = rng.normal(size=(n, 3)) * rng.uniform(0.5, 12, (n, 1))
    rgb = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    cls = rng.integers(0, 8, n, dtype=np.uint8)
    got = render_panorama(pts, rgb, cls)
    want = np.zeros((5, ROWS, COLS), np.uint8)
    want[3], want[4] = 255, 7
    best = np.full((ROWS, COLS), np.inf)
    for i, (x, y, z) in enumerate(pts):  # the definition, one point at a time
        u = int(np.floor((np.degrees(np.arctan2(x, y)) + 90 + 360) % 360))
        v = int(min(max(np.floor(90 - np.degrees(np.arctan2(z, np.hypot(x, y)))), 0), 179))
        d = float(np.sqrt(x * x + y * y + z * z))
        if d < best[v, u]:
            best[v, u] = d
            want[:3, v, u] = rgb[i]
            want[3, v, u] = min(int(np.floor(min(d, 10) / 10 * 255)), 254)
            want[4, v, u] = cls[i]
    differ = (got != want).any(axis=0)
    assert differ.sum() <= max(1, 0.001 * (want[3] != 255).sum()), differ.sum()
    both = differ & (got[3] != 255) & (want[3] != 255)
    assert np.all(np.abs(got[3][both].astype(int) - want[3][both]) <= 1)


@pytest.mark.parametrize("x_positive", [False, True])
def test_the_polynomial_arctan2_is_numpys_within_2e5_degrees(x_positive: bool) -> None:
    """Every octant, the axes and diagonals, signed zeros, magnitudes from 1e-20 to 1e20:
    within 2e-5 degrees of float64 arctan2 (float32 spacing near 180 is 1.5e-5; a wrong
    reflection is off by degrees, a wrong sign by twice the angle)."""
    rng = np.random.default_rng(0)
    n = 200_000
    y = rng.normal(size=n) * 10.0 ** rng.uniform(-20, 20, n)
    x = rng.normal(size=n) * 10.0 ** rng.uniform(-20, 20, n)
    x[: n // 4] = y[: n // 4] * rng.choice([-1.0, 1.0], n // 4)  # the diagonals
    special = [(0.0, 0.0), (-0.0, 0.0), (0.0, -0.0), (-0.0, -0.0), (1.0, 0.0), (-1.0, 0.0),
               (0.0, 1.0), (0.0, -1.0), (1.0, -0.0), (-3.0, -0.0), (5e-39, 1.0),
               (1.0, 5e-39)]  # fmt: skip
    y[: len(special)], x[: len(special)] = np.array(special).T
    if x_positive:
        x = np.abs(x)
    y32, x32 = y.astype(np.float32), x.astype(np.float32)
    out, t, s = (np.empty(n, np.float32) for _ in range(3))
    _atan2_deg(y32, x32, out, t, s, np.empty(n, bool), x_positive=x_positive)
    want = np.degrees(np.arctan2(y32.astype(np.float64), x32.astype(np.float64)))
    assert np.abs(out - want).max() <= 2e-5
    assert np.array_equal(np.signbit(out), np.signbit(want))  # the signed zeros and 180s


def test_reprojection_is_within_the_quantisation() -> None:
    rng = np.random.default_rng(5)
    pts = rng.normal(size=(20000, 3)) * 4
    pts = pts[np.linalg.norm(pts, axis=1) < 9.9]
    pano = render_panorama(pts, np.zeros((len(pts), 3), np.uint8), np.zeros(len(pts), np.uint8))
    back, _rgb, _cls = reproject(pano)
    u, v, d = pixel_of(back)
    u0, v0, _ = pixel_of(pts)
    # each re-projected point falls in its own pixel, at the distance of its depth bin
    filled = np.flatnonzero(pano[3].ravel() != 255)
    assert set((v * COLS + u).tolist()) == set(filled.tolist())
    assert set(filled.tolist()) <= set((v0 * COLS + u0).tolist())
    # nearest-point distances agree within half a depth step (10 m / 255 / 2)
    lin = v * COLS + u
    nearest = np.full(ROWS * COLS, np.inf)
    np.minimum.at(nearest, v0 * COLS + u0, np.linalg.norm(pts, axis=1))
    assert np.max(np.abs(d - nearest[lin])) <= 10 / 255 / 2 + 1e-9
    dirs = pixel_directions()
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=-1), 1.0)


def test_the_nearest_point_wins_however_close_the_two_are() -> None:
    # two points on one ray, 2 µm apart (the float32 squared distance resolves 0.2 µm at 5 m;
    # an int key of the distance to a millimetre would not), the farther first
    pts = np.array([[5.000002, 0.0, 0.0], [5.0, 0.0, 0.0], [5.0, 0.0, 0.0]])
    pano = render_panorama(pts, np.zeros((3, 3), np.uint8), np.array([1, 2, 3], np.uint8))
    assert pano[4, 90, 180] == 2  # the nearer; of the two equal ones, the lower index
    pano = render_panorama(pts[::-1], np.zeros((3, 3), np.uint8), np.array([3, 2, 1], np.uint8))
    assert pano[4, 90, 180] == 3


def test_fill_holes_fills_surface_holes_only() -> None:
    """An empty pixel takes its nearest neighbour's point and code where at least 7 of its 8
    neighbours are filled within 2 codes (columns wrap); not on a silhouette, not between
    two depths."""
    code = np.full((ROWS, COLS), 255, np.uint8)
    idx = np.full((ROWS, COLS), 99, np.int64)
    code[10:15, 10:15] = 50  # a surface with a hole at (12, 12)
    code[11, 13] = 51  # a neighbour nearer is 50: the least code wins
    code[12, 12] = 255
    idx[10:15, 10:15] = np.arange(25).reshape(5, 5)
    code[40:43, 40:43] = 80  # two depths: 8 neighbours filled but 80 and 90
    code[42, 40:43] = 90
    code[41, 41] = 255
    code[60:62, 60:63] = 30  # a silhouette: (62, 61) has 6 filled neighbours
    code[62, 60] = code[62, 62] = code[63, 60] = 30
    code[100:103, 358:360] = 20  # wrap: (101, 0) sees columns 358..359 and 1
    code[100:103, 0:2] = 20
    code[101, 0] = 255
    code[150:153, 150:154] = 70  # two holes side by side: 7 filled neighbours each
    code[151, 151] = code[151, 152] = 255
    before = code.copy()
    n = fill_holes(code.ravel(), idx.ravel())
    assert code[12, 12] == 50 and idx[12, 12] == idx[11, 11]  # the first of the least
    assert code[41, 41] == 255 and code[62, 61] == 255
    assert code[101, 0] == 20
    assert code[151, 151] == 70 and code[151, 152] == 70
    assert n == 4 and (code != before).sum() == 4
    # and the renderer's option: a grid of points with one point taken out
    ys, zs = np.meshgrid(np.linspace(-0.5, 0.5, 61), np.linspace(-0.5, 0.5, 61))
    pts = np.stack([np.full(ys.size, 3.0), ys.ravel(), zs.ravel()], 1)
    u, v, _ = pixel_of(pts)
    pts = pts[~((u == 181) & (v == 89))]
    cloud = RenderCloud.from_arrays(pts)
    assert Renderer().render(cloud)[3, 89, 181] == 255
    assert Renderer().render(cloud, fill=True)[3, 89, 181] == int(3.0 / 10 * 255)
