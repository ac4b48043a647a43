"""The metrics of SPEC §6 (egonav_model.metrics), on hand-computed cases: walls at known
distances, doors and gaps, copies of the truth, speeds and accelerations worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from egonav_data.classes import CLASS_NAMES
from egonav_data.stages import panorama as pano_stage
from egonav_data.stages.panorama import pixel_of, render_panorama, reproject
from egonav_model.errors import ConfigError, ShapeError
from egonav_model.metrics import (
    CLASS_IDS,
    COLLISION_CLASSES,
    ade,
    best_of_1,
    branch_assignments,
    branch_coverage,
    collided_steps,
    collision_free_curve,
    collision_free_score,
    collision_tree,
    fde,
    fde_of_best_ade,
    first_collisions,
    mean_interval,
    min_ade,
    min_fde,
    panorama_points,
    per_step_error_of_best,
    smoothness,
    smoothness_of_samples,
    window_metrics,
)

N = 100
DT = 0.05
FLOOR, STAIR, DOOR, WALL, OBSTACLE, HUMAN, TERRAIN, OTHER = range(8)
HALF_BIN_M = 10.0 / 255 / 2
"""Half a depth code: the most a decoded depth is off."""
PIXEL_HALF_DIAGONAL_RAD = math.radians(math.sqrt(0.5))
"""The most a direction inside a 1-degree pixel is off its centre."""


def _straight(n: int = N, speed_mps: float = 1.0, y_m: float = 0.0) -> NDArray[np.float64]:
    """(n, 3) future positions along +X from the origin: step i (0-based) at speed * dt * (i+1)."""
    x = speed_mps * DT * (np.arange(n) + 1)
    return np.stack([x, np.full(n, y_m), np.zeros(n)], axis=1)


def _wall(x_m: float, spacing_m: float = 0.01, half_m: float = 1.0) -> NDArray[np.float64]:
    """(M, 3) a square grid of points on the plane x = x_m, y and z in [-half, half]."""
    g = np.arange(-half_m, half_m + 1e-9, spacing_m)
    y, z = np.meshgrid(g, g, indexing="ij")
    return np.stack([np.full(y.size, x_m), y.ravel(), z.ravel()], axis=1)


def _floor(z_m: float = -1.25, spacing_m: float = 0.05) -> NDArray[np.float64]:
    g = np.arange(-3.0, 3.0 + 1e-9, spacing_m)
    x, y = np.meshgrid(g, g, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z_m)], axis=1)


def _render(*parts: tuple[NDArray[np.float64], int]) -> NDArray[np.uint8]:
    """A panorama of point sets (M, 3) in E, each of one class, rendered by the package."""
    pts = np.concatenate([p for p, _ in parts])
    cls = np.concatenate([np.full(len(p), c, np.uint8) for p, c in parts])
    return render_panorama(pts, np.zeros((len(pts), 3), np.uint8), cls)


# ----------------------------------------------------------------------------- conventions
def test_class_ids_and_codes_match_the_data_package() -> None:
    assert tuple(CLASS_IDS) == CLASS_NAMES
    assert [CLASS_NAMES[c] for c in COLLISION_CLASSES] == [
        "floor",
        "stair",
        "wall",
        "obstacle",
        "terrain",
    ]
    assert pano_stage.EMPTY_DEPTH == 255 and pano_stage.DEPTH_MAX_M == 10.0
    assert CLASS_IDS["other"] == pano_stage.EMPTY_CLASS


def test_panorama_points_bring_rendered_points_back_within_the_quantisation() -> None:
    rng = np.random.default_rng(0)
    # one point in each of 400 distinct pixels, anywhere inside its pixel, 0.3 .. 9.9 m away
    lin = rng.choice(180 * 360, 400, replace=False)
    v, u = lin // 360, lin % 360
    elev = np.radians(90.0 - (v + rng.uniform(0.05, 0.95, v.size)))
    az = np.radians(u + rng.uniform(0.05, 0.95, u.size) - 90.0)
    d = rng.uniform(0.3, 9.9, lin.size)
    pts = (
        np.stack([np.cos(elev) * np.sin(az), np.cos(elev) * np.cos(az), np.sin(elev)], axis=1)
        * d[:, None]
    )
    pu, pv, _ = pixel_of(pts)
    assert (pu == u).all() and (pv == v).all()  # the construction hits the pixels it meant
    pano = _render((pts, WALL))
    got = panorama_points(pano)
    assert got.shape == (400, 3) and got.dtype == np.float64
    # match by pixel: the decoded points come out in row-major pixel order
    want = pts[np.argsort(lin)]
    err = np.linalg.norm(got - want, axis=1)
    bound = HALF_BIN_M + np.linalg.norm(want, axis=1) * PIXEL_HALF_DIAGONAL_RAD + 1e-6
    assert (err <= bound).all()
    # depth alone is within half a code: the decoded distance is the bin's middle
    assert np.abs(np.linalg.norm(got, axis=1) - np.linalg.norm(want, axis=1)).max() <= (
        HALF_BIN_M + 1e-6
    )


def test_panorama_axes_ahead_is_plus_x_left_is_plus_y_up_is_plus_z() -> None:
    pts = np.array([[4.0, 0.0, 0.0], [0.0, 3.0, 0.0], [0.0, 0.0, 2.0], [-1.0, 0.0, -1.0]])
    got = panorama_points(_render((pts, OBSTACLE)))
    # row-major order: the up point (row 0), then the horizon's left (col 90) and ahead (180),
    # then behind and below (row 135, col 0)
    want = np.array([[0.0, 0.0, 2.0], [0.0, 3.0, 0.0], [4.0, 0.0, 0.0], [-1.0, 0.0, -1.0]])
    bound = HALF_BIN_M + np.linalg.norm(want, axis=1) * PIXEL_HALF_DIAGONAL_RAD
    assert (np.linalg.norm(got - want, axis=1) <= bound).all()


def test_panorama_points_keep_only_the_collision_classes_and_drop_far_pixels() -> None:
    ahead = np.array([[2.0, 0.0, 0.0]])
    for c in range(8):
        got = panorama_points(_render((ahead, c)))
        assert len(got) == (1 if c in (FLOOR, STAIR, WALL, OBSTACLE, TERRAIN) else 0), c
    assert len(panorama_points(_render((ahead, DOOR)), classes=(DOOR,))) == 1
    # a point at 12 m (or at 9.97 m, the same last code 254) is far: dropped by default
    for dist in (12.0, 9.97):
        pano = _render((np.array([[dist, 0.0, 0.0]]), WALL))
        assert pano[3, 90, 180] == 254
        assert len(panorama_points(pano)) == 0
        kept = panorama_points(pano, drop_far=False)
        np.testing.assert_allclose(np.linalg.norm(kept, axis=1), [254.5 / 255 * 10])
    # an empty panorama holds no point
    assert panorama_points(_render((np.zeros((0, 3)), WALL))).shape == (0, 3)


def test_panorama_points_agree_with_the_data_package_reprojection() -> None:
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(3000, 3)) * 4.0
    cls = rng.integers(0, 8, len(pts)).astype(np.uint8)
    pano = render_panorama(pts, np.zeros((len(pts), 3), np.uint8), cls)
    ref_pts, _rgb, ref_cls = reproject(pano)
    mine = panorama_points(pano, classes=range(8), drop_far=False)
    np.testing.assert_allclose(mine, ref_pts, atol=1e-12)
    keep = np.isin(ref_cls, COLLISION_CLASSES) & (pano[3][pano[3] != 255] < 254)
    np.testing.assert_allclose(panorama_points(pano), ref_pts[keep], atol=1e-12)


# ----------------------------------------------------------------------------- collisions
def test_straight_path_into_a_wall_collides_at_exactly_the_right_step() -> None:
    # step i is at x = 0.05 (i + 1). Wall at x = 2: step 35 (x = 1.80) is 0.20 m off, no
    # point within 0.16 m; step 36 (x = 1.85) is 0.15 m off, its 0.16 m ball cuts a disc of
    # radius 0.056 m from the 1 cm grid, about 97 points > 10. Steps 36..42 (x 1.85..2.15)
    # are within 0.15 m of the wall; step 43 (x = 2.20) is past it.
    path, wall = _straight(), _wall(2.0)
    assert first_collisions(path[None], wall).tolist() == [36]
    hit = collided_steps(path[None], wall)[0]
    assert np.flatnonzero(hit).tolist() == list(range(36, 43))
    curve = collision_free_curve(path[None], wall)
    assert curve[:36].tolist() == [1.0] * 36 and curve[36:].tolist() == [0.0] * 64
    # a larger radius: step 35 (0.20 m off) now collides, step 34 (0.25 m off) touches one point
    assert first_collisions(path[None], wall, radius_m=0.25).tolist() == [35]
    # a wall at x = 0.1: the very first step (x = 0.05) collides, the score is 0
    assert first_collisions(path[None], _wall(0.1)).tolist() == [0]
    # a wall beyond the path's end (x = 5.0 at step 99, 0.5 m short): no collision, n - 1
    assert first_collisions(path[None], _wall(5.5)).tolist() == [N - 1]


def test_collision_free_score_through_the_panorama() -> None:
    # the same wall rendered: 1-degree pixels at 2 m are 3.5 cm apart, so the ball must come
    # closer than on the 1 cm grid: at step 36 (0.15 m off) its 0.056 m disc holds about 8
    # pixels' points, not more than 10; at step 37 (0.10 m off) its 0.125 m disc about 40
    path = _straight()
    pano = _render((_wall(2.0), WALL), (_floor(), FLOOR))
    score = collision_free_score(path, pano)
    assert score == 37
    assert score == int(first_collisions(path[None], collision_tree(pano))[0])
    # the floor 1.25 m below a walker at torso height is never a collision
    assert collision_free_score(path, _render((_floor(), FLOOR))) == N - 1


def test_a_door_or_a_gap_in_the_wall_is_no_collision() -> None:
    path, wall = _straight(), _wall(2.0)
    in_door = (np.abs(wall[:, 1]) < 0.5) & (wall[:, 2] > -1.0)  # a 1 m wide doorway
    door_scene = _render((wall[~in_door], WALL), (wall[in_door], DOOR), (_floor(), FLOOR))
    assert collision_free_score(path, door_scene) == N - 1
    # ... but with the door counted as solid, the path collides in it
    assert collision_free_score(path, door_scene, classes=(WALL, DOOR)) == 37
    gap_scene = _render((wall[~in_door], WALL), (_floor(), FLOOR))
    assert collision_free_score(path, gap_scene) == N - 1
    # a path 0.8 m to the left goes into the wall beside the doorway
    assert collision_free_score(_straight(y_m=0.8), gap_scene) == 37


def test_points_of_excluded_classes_never_collide() -> None:
    path, wall = _straight(), _wall(2.0)
    for c in (DOOR, HUMAN, OTHER):
        pano = _render((wall, c))
        assert collision_free_score(path, pano) == N - 1, CLASS_NAMES[c]
    assert collision_free_score(path, _render((wall, HUMAN)), classes=(HUMAN,)) == 37


def test_min_hits_points_or_fewer_never_collide() -> None:
    path = _straight()
    # points stacked on step 19 (x = 1.0): the first step within 0.16 m is 16 (x = 0.85)
    at_step_19 = np.repeat(path[19:20], 11, axis=0)
    # more than min_hits = 10 are needed: 10 points on the path are no collision ...
    assert first_collisions(path[None], at_step_19[:10]).tolist() == [N - 1]
    # ... 11 are, though the cloud holds fewer than k = 20 points (all of them are nearest)
    assert first_collisions(path[None], at_step_19).tolist() == [16]
    # parameters: min_hits 0 makes one point a collision; a 1 cm radius, only step 19's
    assert first_collisions(path[None], at_step_19[:1], min_hits=0, k=1).tolist() == [16]
    assert first_collisions(path[None], at_step_19, radius_m=0.01).tolist() == [19]
    # an empty cloud (as a tree too): nothing collides
    assert first_collisions(path[None], np.zeros((0, 3))).tolist() == [N - 1]
    assert first_collisions(path[None], cKDTree(np.zeros((0, 3)))).tolist() == [N - 1]
    assert collision_free_curve(path[None], np.zeros((0, 3))).tolist() == [1.0] * N
    with pytest.raises(ConfigError, match="k .* must exceed min_hits"):
        first_collisions(path[None], at_step_19, k=10, min_hits=10)
    with pytest.raises(ConfigError, match="radius_m"):
        first_collisions(path[None], at_step_19, radius_m=0.0)


def _brute_force_scores(
    preds: NDArray[np.float64], cloud: NDArray[np.float64], radius: float, k: int, hits: int
) -> list[int]:
    """SPEC §6 as written: the k nearest points, how many within radius, first step with more."""
    out = []
    for q in preds:
        d = np.linalg.norm(q[:, None, :] - cloud[None], axis=-1)
        nearest = np.sort(d, axis=1)[:, :k]
        collided = (nearest <= radius).sum(axis=1) > hits
        out.append(int(np.argmax(collided)) if collided.any() else len(q) - 1)
    return out


def test_batched_collisions_equal_the_single_form_and_the_definition() -> None:
    rng = np.random.default_rng(3)
    blob = rng.uniform([0.5, -1.5, -0.5], [3.0, 1.5, 0.5], size=(20000, 3))
    cls = rng.choice([WALL, DOOR, OBSTACLE], len(blob)).astype(np.uint8)
    pano = render_panorama(blob, np.zeros((len(blob), 3), np.uint8), cls)
    heading = np.r_[rng.uniform(-1.2, 1.2, 6), np.pi, 2.0]  # 6 into the blob, 2 away
    speed = rng.uniform(0.3, 1.5, 8)
    t = DT * (np.arange(N) + 1)
    preds = np.stack(
        [
            np.cos(heading)[:, None] * speed[:, None] * t,
            np.sin(heading)[:, None] * speed[:, None] * t,
            rng.normal(scale=0.05, size=(8, N)),
        ],
        axis=-1,
    )
    cloud = panorama_points(pano)
    for radius, k, hits in ((0.16, 20, 10), (0.3, 8, 3)):
        batched = first_collisions(preds, cloud, radius_m=radius, k=k, min_hits=hits)
        single = [collision_free_score(p, pano, radius_m=radius, k=k, min_hits=hits) for p in preds]
        assert batched.tolist() == single == _brute_force_scores(preds, cloud, radius, k, hits)
        # the case tells collisions at different steps apart, and has none too
        assert len(set(single)) > 3 and single[-2:] == [N - 1, N - 1]
        hit = collided_steps(preds, cloud, radius_m=radius, k=k, min_hits=hits)
        alive = ~np.logical_or.accumulate(hit, axis=1)
        curve = collision_free_curve(preds, cloud, radius_m=radius, k=k, min_hits=hits)
        np.testing.assert_allclose(curve, alive.mean(axis=0))
        assert curve[-1] == pytest.approx(2 / 8) and (np.diff(curve) <= 0).all()


# ----------------------------------------------------------------------------- best of N
def test_a_copy_of_the_truth_has_zero_displacement_errors() -> None:
    truth = _straight() + np.random.default_rng(4).normal(scale=0.1, size=(N, 3))
    assert ade(truth, truth) == 0.0 and fde(truth, truth) == 0.0
    both = np.stack([truth + 1.0, truth])
    assert min_ade(both, truth) == 0.0 and min_fde(both, truth) == 0.0
    assert best_of_1(both, truth) == pytest.approx(math.sqrt(3.0))


def test_min_ade_picks_the_right_sample_and_min_fde_its_own() -> None:
    truth = _straight()
    left = np.array([0.0, 1.0, 0.0])
    a = truth + 0.3 * left  # ADE 0.3, FDE 0.3
    b = truth + 0.1 * left  # ADE 0.1, FDE 0.1: the best ADE
    c = truth + 0.5 * left
    c[-1] = truth[-1]  # ADE 0.5 * 99 / 100 = 0.495, FDE 0: the best FDE
    preds = np.stack([a, b, c])
    assert min_ade(preds, truth) == pytest.approx(0.1)
    assert best_of_1(preds, truth) == pytest.approx(0.3)
    assert min_fde(preds, truth) == pytest.approx(0.0)
    assert fde_of_best_ade(preds, truth) == pytest.approx(0.1)
    np.testing.assert_allclose(per_step_error_of_best(preds, truth), np.full(N, 0.1))
    assert ade(c, truth) == pytest.approx(0.495)
    # 3-D distance: an offset of (0.3, 0.4, 0) is 0.5 m
    assert ade(truth + [0.3, 0.4, 0.0], truth) == pytest.approx(0.5)


# ----------------------------------------------------------------------------- smoothness
def test_smoothness_of_straight_lines_by_hand() -> None:
    truth = _straight(speed_mps=1.0)
    # a shifted copy (in space, or one step later in time) has the same speeds: perfect, inf
    assert smoothness(truth + [0.5, -0.2, 0.1], truth) == math.inf
    # ... which float64 rounding alone would have made some 1e13
    assert 1e9 < smoothness(truth + [0.5, -0.2, 0.1], truth, exact_tol=0.0) < math.inf
    assert smoothness(truth + DT * np.array([1.0, 0.0, 0.0]), truth) == math.inf
    # 1.5 m/s against 1.0 m/s: |s - ŝ| = 0.5 every step, accelerations 0 -> 1 / 0.5
    assert smoothness(_straight(speed_mps=1.5), truth) == pytest.approx(2.0)
    # the speed's unit follows dt: at dt = 0.1 s the same positions move at half the speed
    assert smoothness(_straight(speed_mps=1.5), truth, dt_s=0.1) == pytest.approx(4.0)


def test_smoothness_uses_signed_acceleration_along_the_path() -> None:
    # step lengths 0.05, 0.10, 0.05 m: speeds 1, 2, 1 m/s, accelerations +20, -20 m/s²
    truth = np.cumsum(np.array([[0, 0, 0], [0.05, 0, 0], [0.10, 0, 0], [0.05, 0, 0]]), axis=0)
    # 0.10, 0.05, 0.10 m: speeds 2, 1, 2, accelerations -20, +20 (and sideways: speed only)
    pred = np.cumsum(np.array([[0, 0, 0], [0, 0.10, 0], [0, 0.05, 0], [0, 0.10, 0]]), axis=0)
    # mean |s - ŝ| = 1, mean |a - â| = 40: 1 / 41 (unsigned accelerations would give 1 / 1)
    assert smoothness(pred, truth) == pytest.approx(1.0 / 41.0)
    both = np.stack([pred, truth + 1.0, np.cumsum(np.full((4, 3), [0.05, 0, 0]), axis=0)])
    singles = [smoothness(p, truth) for p in both]
    assert singles[1] == math.inf
    assert smoothness_of_samples(both, truth) == math.inf  # the copy makes the mean inf
    assert smoothness_of_samples(both[[0, 2]], truth) == pytest.approx(
        (singles[0] + singles[2]) / 2
    )
    with pytest.raises(ShapeError, match="at least 3 steps"):
        smoothness(truth[:2], truth[:2])


def test_batched_forms_equal_single_forms_on_random_data() -> None:
    rng = np.random.default_rng(5)
    truth = np.cumsum(rng.normal(scale=0.05, size=(N, 3)), axis=0)
    preds = truth[None] + np.cumsum(rng.normal(scale=0.02, size=(7, N, 3)), axis=1)
    ades = [ade(p, truth) for p in preds]
    fdes = [fde(p, truth) for p in preds]
    assert min_ade(preds, truth) == pytest.approx(min(ades))
    assert best_of_1(preds, truth) == pytest.approx(ades[0])
    assert min_fde(preds, truth) == pytest.approx(min(fdes))
    assert fde_of_best_ade(preds, truth) == pytest.approx(fdes[int(np.argmin(ades))])
    assert smoothness_of_samples(preds, truth) == pytest.approx(
        float(np.mean([smoothness(p, truth) for p in preds]))
    )
    pano = render_panorama(
        rng.uniform(-3, 3, size=(20000, 3)),
        np.zeros((20000, 3), np.uint8),
        np.full(20000, WALL, np.uint8),
    )
    m = window_metrics(preds, truth, pano)
    assert m.best_of_k == pytest.approx(min(ades)) and m.best_of_1 == pytest.approx(ades[0])
    assert m.min_fde == pytest.approx(min(fdes)) and m.samples == 7
    assert m.collision_free == pytest.approx(
        np.mean([collision_free_score(p, pano) for p in preds])
    )
    assert m.collision_free_truth == collision_free_score(truth, pano)


# ----------------------------------------------------------------------------- intervals
def test_mean_interval_on_known_data() -> None:
    # mean 3, s = sqrt(2.5), s / sqrt(5) = sqrt(0.5), z(97.5%) = 1.959964
    got = mean_interval([1.0, 2.0, 3.0, 4.0, 5.0, math.inf, math.nan])
    half = 1.959964 * math.sqrt(0.5)
    assert got.mean == pytest.approx(3.0)
    assert (got.low, got.high) == pytest.approx((3.0 - half, 3.0 + half), abs=1e-5)
    assert (got.n, got.n_left_out, got.method) == (5, 2, "normal")
    wide = mean_interval([1.0, 2.0, 3.0, 4.0, 5.0], confidence=0.99)
    assert wide.high - wide.low == pytest.approx(2 * 2.575829 * math.sqrt(0.5), abs=1e-5)
    boot = mean_interval(np.arange(10.0), method="bootstrap", seed=7)
    assert boot == mean_interval(np.arange(10.0), method="bootstrap", seed=7)
    assert 2.0 < boot.low < 4.5 == boot.mean < boot.high < 7.0
    flat = mean_interval(np.full(20, 2.5), method="bootstrap")
    assert (flat.low, flat.mean, flat.high) == (2.5, 2.5, 2.5)
    one = mean_interval([4.0])
    assert one.mean == 4.0 and math.isnan(one.low) and math.isnan(one.high)
    assert math.isnan(mean_interval([]).mean)
    assert mean_interval([1.0, 2.0]).as_dict()["n"] == 2


# ----------------------------------------------------------------------------- forks
def test_branch_coverage_at_a_t_fork() -> None:
    # approach along +X to a T at x = 3; branches left (+Y) and right (-Y) from the junction
    fork = np.array([3.0, 0.0, 0.0])
    left = np.array([fork, fork + [0.0, 8.0, 0.0]])
    right = np.array([fork, fork + [0.0, -8.0, 0.0]])

    def walk(end: list[float]) -> NDArray[np.float64]:  # straight to the fork, then to `end`
        first = np.linspace([0.0, 0.0, 0.0], fork, N // 2)
        return np.concatenate([first, np.linspace(fork, end, N - N // 2)])

    goes_left = walk([3.3, 3.0, 0.4])  # 0.3 m off the branch line, 0.4 m higher
    goes_right = walk([2.6, -2.5, 0.0])
    stops_short = np.linspace([0.0, 0.0, 0.0], [2.5, 0.0, 0.0], N)  # never reaches it
    straight_on = walk([6.0, 0.5, 0.0])  # through the junction's far wall, 3 m off both
    branches = [left, right]
    got = branch_assignments(np.stack([goes_left, goes_right, stops_short, straight_on]), branches)
    assert got.tolist() == [0, 1, -1, -1]
    assert branch_coverage(np.stack([goes_left, stops_short]), branches, taken=0) == (True, False)
    assert branch_coverage(np.stack([goes_left, stops_short]), branches, taken=1) == (
        False,
        False,
    )
    assert branch_coverage(np.stack([goes_right, goes_left]), branches, taken=1) == (True, True)
    # in 3-D the 0.4 m rise counts: at a 0.45 m tolerance the left walk is 0.5 m off
    assert branch_assignments(goes_left[None], branches, tolerance_m=0.45).tolist() == [0]
    assert branch_assignments(
        goes_left[None], branches, tolerance_m=0.45, planar=False
    ).tolist() == [-1]
    with pytest.raises(ConfigError, match="taken"):
        branch_coverage(goes_left[None], branches, taken=2)


# ----------------------------------------------------------------------------- bad input
def test_wrong_shapes_are_shape_errors_that_say_what_to_do() -> None:
    path = _straight()
    with pytest.raises(ShapeError, match=r"\(5, 180, 360\) uint8"):
        collision_free_score(path, np.zeros((180, 360, 5), np.uint8))
    with pytest.raises(ShapeError, match=r"\(n, 3\)"):
        collision_free_score(path[:, :2], _render((_wall(2.0), WALL)))
    with pytest.raises(ShapeError, match=r"preds\[None\]"):
        min_ade(path, path)
    with pytest.raises(ShapeError, match="99 steps but the truth has 100"):
        min_ade(path[None, :99], path)
    with pytest.raises(ShapeError, match="NaN"):
        ade(np.full((N, 3), np.nan), path)
    with pytest.raises(ConfigError, match="classes"):
        panorama_points(_render((_wall(2.0), WALL)), classes=(8,))
    assert issubclass(ShapeError, ValueError) and issubclass(ConfigError, ValueError)
