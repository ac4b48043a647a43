"""The panorama of SPEC §3.4: conventions, z-buffer against brute force, re-projection."""

from __future__ import annotations

import numpy as np
import pytest

from egonav_data.stages.panorama import (
    COLS,
    ROWS,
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
    assert _one([20.0, 0.0, 0.0])[3, 90, 180] == 255  # beyond 10 m: coded as 10 m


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
            want[3, v, u] = int(np.floor(min(d, 10) / 10 * 255))
            want[4, v, u] = cls[i]
    np.testing.assert_array_equal(got, want)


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
    # two points on one ray, 80 nm apart (float32 would call them equal), the farther first
    pts = np.array([[5.00000008, 0.0, 0.0], [5.0, 0.0, 0.0], [5.0, 0.0, 0.0]])
    pano = render_panorama(pts, np.zeros((3, 3), np.uint8), np.array([1, 2, 3], np.uint8))
    assert pano[4, 90, 180] == 2  # the nearer; of the two equal ones, the lower index
    pano = render_panorama(pts[::-1], np.zeros((3, 3), np.uint8), np.array([3, 2, 1], np.uint8))
    assert pano[4, 90, 180] == 3
