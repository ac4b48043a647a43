"""The metrics of SPEC §6: collision-free score, smoothness, best of N; and what the evaluation
tables and plots build from them (per-step curves, intervals over windows, branch coverage).

Every function is pure numpy and scipy. Positions are metres in the ego frame E(t) of the
prediction time t, the frame the panorama of t is rendered in (SPEC §1: origin at the body,
+X the heading, +Y left, +Z up); a trajectory is (n, 3), n future steps at 20 Hz, and a set of
samples is (K, n, 3).

The panorama is decoded here rather than through `egonav_data`, whose public API
(`egonav_data.__all__`) does not export its re-projection: the layout is SPEC §3.4, as
`egonav_data.stages.panorama` renders it, and tests/test_metrics.py checks that the two agree.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from dataclasses import asdict, dataclass
from functools import lru_cache
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree
from scipy.stats import norm

from .errors import ConfigError, ShapeError

__all__ = [
    "CLASS_IDS",
    "COLLISION_CLASSES",
    "DT_S",
    "EXACT_TOLERANCE",
    "K_NEAREST",
    "MIN_HITS",
    "RADIUS_M",
    "Interval",
    "WindowMetrics",
    "ade",
    "best_of_1",
    "branch_assignments",
    "branch_coverage",
    "collided_steps",
    "collision_free_curve",
    "collision_free_score",
    "collision_tree",
    "displacement_errors",
    "fde",
    "fde_of_best_ade",
    "first_collisions",
    "mean_interval",
    "min_ade",
    "min_fde",
    "panorama_points",
    "per_step_error_of_best",
    "smoothness",
    "smoothness_of_samples",
    "window_metrics",
]

# ----------------------------------------------------------------------------- conventions
CLASS_IDS = {
    "floor": 0,
    "stair": 1,
    "door": 2,
    "wall": 3,
    "obstacle": 4,
    "human": 5,
    "terrain": 6,
    "other": 7,
}
"""The 8 classes of SPEC §3.3 in the reference pipeline's order (egonav_data.classes)."""
COLLISION_CLASSES: tuple[int, ...] = (0, 1, 3, 4, 6)
"""Classes a body cannot pass through (SPEC §6): floor, stair, wall, obstacle, terrain; not
door, human (movable) or other (no label, sky, empty pixels)."""

DT_S = 0.05
"""The state grid's step (20 Hz), s."""
RADIUS_M, K_NEAREST, MIN_HITS = 0.16, 20, 10
"""SPEC §6: a step collides when more than MIN_HITS of its K_NEAREST points lie within RADIUS_M."""

_ROWS, _COLS = 180, 360
_DEPTH_MAX_M = 10.0
_EMPTY_DEPTH = 255
"""The D channel's code of an empty pixel."""
_FAR_DEPTH = 254
"""The D channel's last code: d >= 254/255 * 10 m (about 9.96 m), which holds every point at
the 10 m range or beyond (the renderer never writes 255 for a point)."""
_CHANNEL_D, _CHANNEL_S = 3, 4


# ----------------------------------------------------------------------------- panorama
@lru_cache(maxsize=1)
def _pixel_directions() -> NDArray[np.float64]:
    """(180, 360, 3) unit vectors in E through each pixel's centre (row v + 0.5, col u + 0.5).

    Row v holds elevations in (89 - v, 90 - v] degrees (up is row 0); column u holds
    atan2(x, y) in [u - 90, u - 89) degrees, so +X (ahead) is column 180, +Y (left) 90 and
    behind 0 (SPEC §3.4)."""
    v, u = np.meshgrid(np.arange(_ROWS) + 0.5, np.arange(_COLS) + 0.5, indexing="ij")
    elevation = np.radians(90.0 - v)
    azimuth = np.radians(u - 90.0)  # atan2(x, y): from +Y toward +X
    horizontal = np.cos(elevation)
    out = np.stack(
        [horizontal * np.sin(azimuth), horizontal * np.cos(azimuth), np.sin(elevation)], axis=-1
    )
    out.setflags(write=False)
    return out


def _decode_depth_m(code: NDArray[np.uint8]) -> NDArray[np.float64]:
    """Depth (m) of D codes: the middle of the code's bin, (D + 0.5) / 255 * 10, which is
    within 10 / 255 / 2 (about 0.02 m) of every distance that floor(d / 10 * 255) maps to D."""
    return (code.astype(np.float64) + 0.5) * (_DEPTH_MAX_M / 255.0)


def _check_panorama(panorama: ArrayLike) -> NDArray[np.uint8]:
    pano = np.asarray(panorama)
    if pano.shape != (5, _ROWS, _COLS) or pano.dtype != np.uint8:
        raise ShapeError(
            f"a panorama is (5, 180, 360) uint8 (R, G, B, D, S channel-first, docs/vm.md), got "
            f"{pano.shape} {pano.dtype}; decode the vm table's bytes with "
            "np.frombuffer(b, np.uint8).reshape(5, 180, 360)"
        )
    return pano


def _check_classes(classes: Collection[int]) -> NDArray[np.uint8]:
    ids = np.asarray(sorted({int(c) for c in classes}), np.int64)
    if ids.size and (ids.min() < 0 or ids.max() > 7):
        raise ConfigError(
            f"classes must be the ids 0..7 of docs/vm.md ({CLASS_IDS}), got {sorted(classes)}"
        )
    return ids.astype(np.uint8)


def panorama_points(
    panorama: ArrayLike,
    classes: Collection[int] = COLLISION_CLASSES,
    *,
    drop_far: bool = True,
) -> NDArray[np.float64]:
    """(M, 3) float64 points (m) in the panorama's ego frame E(t): each kept pixel's centre
    direction times its decoded depth, (D + 0.5) / 255 * 10 m.

    panorama: (5, 180, 360) uint8 (SPEC §3.4). Empty pixels (D = 255) are dropped; so are far
    ones (D = 254, 9.96 m or more, where the 10 m range clips) unless `drop_far` is False;
    only pixels whose class (S) is in `classes` are kept (default: floor, stair, wall,
    obstacle, terrain). A point is within about 0.02 m + 0.0124 * d of the rendered point it
    stands for (half a depth bin, and at most 0.71 degrees off the pixel centre)."""
    pano = _check_panorama(panorama)
    ids = _check_classes(classes)
    depth, cls = pano[_CHANNEL_D], pano[_CHANNEL_S]
    keep = depth < (_FAR_DEPTH if drop_far else _EMPTY_DEPTH)
    keep &= np.isin(cls, ids)
    return _pixel_directions()[keep] * _decode_depth_m(depth[keep])[:, None]


def collision_tree(panorama: ArrayLike, classes: Collection[int] = COLLISION_CLASSES) -> cKDTree:
    """A KD-tree of `panorama_points(panorama, classes)`, to build once per window and query
    for every sample (`first_collisions`, `collision_free_curve`)."""
    return _tree(panorama_points(panorama, classes))


def _tree(points: NDArray[np.float64]) -> cKDTree:
    """A KD-tree built for one window's queries: unbalanced, loose nodes (half the build time
    of scipy's defaults on a panorama's points; the neighbours found are the same)."""
    return cKDTree(points, balanced_tree=False, compact_nodes=False)


# ----------------------------------------------------------------------------- validation
def _trajectory(name: str, value: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(value, np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < 1:
        raise ShapeError(
            f"{name} must be (n, 3) positions in metres with n >= 1, got shape {arr.shape}"
        )
    _finite(name, arr)
    return arr


def _samples(name: str, value: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(value, np.float64)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise ShapeError(
            f"{name} must be (K, n, 3) samples of positions in metres with K, n >= 1, got "
            f"shape {arr.shape}; wrap a single trajectory as {name}[None]"
        )
    _finite(name, arr)
    return arr


def _finite(name: str, arr: NDArray[np.float64]) -> None:
    bad = int(np.count_nonzero(~np.isfinite(arr)))
    if bad:
        raise ShapeError(f"{name} holds {bad} NaN or infinite values; drop or repair them first")


def _same_steps(preds: NDArray[np.float64], truth: NDArray[np.float64]) -> None:
    if preds.shape[-2] != truth.shape[0]:
        raise ShapeError(
            f"predictions have {preds.shape[-2]} steps but the truth has {truth.shape[0]}; "
            "compare the same future horizon"
        )


def _collision_params(radius_m: float, k: int, min_hits: int) -> None:
    if not (math.isfinite(radius_m) and radius_m > 0):
        raise ConfigError(f"radius_m must be a positive number of metres, got {radius_m!r}")
    if min_hits < 0:
        raise ConfigError(f"min_hits must be 0 or more, got {min_hits!r}")
    if k <= min_hits:
        raise ConfigError(
            f"k (the nearest points looked at) must exceed min_hits, got k={k!r}, "
            f"min_hits={min_hits!r}: with k <= min_hits no step could ever collide"
        )


# ----------------------------------------------------------------------------- collisions
def collided_steps(
    preds: ArrayLike,
    cloud: ArrayLike | cKDTree,
    *,
    radius_m: float = RADIUS_M,
    k: int = K_NEAREST,
    min_hits: int = MIN_HITS,
    workers: int = 1,
) -> NDArray[np.bool_]:
    """(K, n) bool: whether each step of each sample collides, on its own (not cumulative).

    preds: (K, n, 3) m in E(t). cloud: (M, 3) points m in E(t) (`panorama_points`) or a
    cKDTree of them (`collision_tree`). A step collides when more than `min_hits` of its `k`
    nearest points lie within `radius_m` (distance <= radius_m), i.e. when its
    (min_hits + 1)-th nearest point does: so one KD-tree query of that one neighbour answers
    all K * n positions, and `k` only has to exceed `min_hits`. A cloud of fewer than k points
    is looked at whole (its points are all the nearest there are); a cloud of min_hits points
    or fewer, the empty one included, collides nowhere."""
    q = _samples("preds", preds)
    _collision_params(radius_m, k, min_hits)
    tree = cloud if isinstance(cloud, cKDTree) else _tree(_cloud_points(cloud))
    K, n, _ = q.shape
    need = min_hits + 1
    if tree.n < need:
        return np.zeros((K, n), bool)
    bound = float(np.nextafter(radius_m, np.inf))
    dist, _idx = tree.query(q.reshape(-1, 3), k=[need], distance_upper_bound=bound, workers=workers)
    return (dist[:, 0] <= radius_m).reshape(K, n)


def _cloud_points(cloud: ArrayLike) -> NDArray[np.float64]:
    pts = np.asarray(cloud, np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ShapeError(
            f"a collision cloud is (M, 3) points in metres (panorama_points) or a cKDTree "
            f"(collision_tree), got shape {pts.shape}"
        )
    _finite("cloud", pts)
    return pts


def _first_hit(collided: NDArray[np.bool_]) -> NDArray[np.int64]:
    """(K,) 0-based index of each row's first True, n where there is none."""
    n = collided.shape[1]
    return np.where(collided.any(axis=1), collided.argmax(axis=1), n).astype(np.int64)


def first_collisions(
    preds: ArrayLike,
    cloud: ArrayLike | cKDTree,
    *,
    radius_m: float = RADIUS_M,
    k: int = K_NEAREST,
    min_hits: int = MIN_HITS,
    workers: int = 1,
) -> NDArray[np.int64]:
    """(K,) int64 collision-free scores of samples (K, n, 3) m against one cloud (M, 3) or its
    cKDTree: the 0-based index of each sample's first collided step, n - 1 where none
    collides (SPEC §6). One tree query for all K * n positions (see `collided_steps`)."""
    hit = collided_steps(preds, cloud, radius_m=radius_m, k=k, min_hits=min_hits, workers=workers)
    return np.minimum(_first_hit(hit), hit.shape[1] - 1)


def collision_free_score(
    pred_position_m: ArrayLike,
    panorama: ArrayLike,
    *,
    radius_m: float = RADIUS_M,
    k: int = K_NEAREST,
    min_hits: int = MIN_HITS,
    classes: Collection[int] = COLLISION_CLASSES,
) -> int:
    """Collision-free score (SPEC §6) of one trajectory (n, 3) m in E(t) against the panorama
    (5, 180, 360) uint8 of t: the 0-based index of the first step with more than `min_hits`
    of its `k` nearest re-projected points (classes `classes`) within `radius_m`, and n - 1
    when no step collides. Higher is better; 0..n-1. For many samples of one window use
    `first_collisions` with a `collision_tree`, which builds the tree once."""
    q = _trajectory("pred_position_m", pred_position_m)
    points = panorama_points(panorama, classes)
    return int(first_collisions(q[None], points, radius_m=radius_m, k=k, min_hits=min_hits)[0])


def collision_free_curve(
    preds: ArrayLike,
    cloud: ArrayLike | cKDTree,
    *,
    radius_m: float = RADIUS_M,
    k: int = K_NEAREST,
    min_hits: int = MIN_HITS,
    workers: int = 1,
) -> NDArray[np.float64]:
    """(n,) float64: the share of samples (K, n, 3) not yet collided at each future step, i.e.
    with no collided step at or before it (CFS by time into the future; 1 down to 0)."""
    hit = collided_steps(preds, cloud, radius_m=radius_m, k=k, min_hits=min_hits, workers=workers)
    first = _first_hit(hit)
    return (first[:, None] > np.arange(hit.shape[1])[None, :]).mean(axis=0)


# ----------------------------------------------------------------------------- smoothness
def _speeds(pos: NDArray[np.float64], dt_s: float) -> NDArray[np.float64]:
    """(..., n - 1) speeds m/s of positions (..., n, 3)."""
    return np.linalg.norm(np.diff(pos, axis=-2), axis=-1) / dt_s


def _smoothness_denominator(
    preds: NDArray[np.float64], truth: NDArray[np.float64], dt_s: float
) -> NDArray[np.float64]:
    """(K,) mean |s - ŝ| + mean |a - â| of samples (K, n, 3) against the truth (n, 3)."""
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ConfigError(f"dt_s must be a positive number of seconds, got {dt_s!r}")
    if truth.shape[0] < 3:
        raise ShapeError(
            f"smoothness needs at least 3 steps (2 speeds, 1 acceleration), got {truth.shape[0]}"
        )
    s_hat, s = _speeds(preds, dt_s), _speeds(truth, dt_s)
    a_hat, a = np.diff(s_hat, axis=-1) / dt_s, np.diff(s) / dt_s
    out: NDArray[np.float64] = np.abs(s_hat - s).mean(axis=-1) + np.abs(a_hat - a).mean(axis=-1)
    return out


EXACT_TOLERANCE = 1e-6
"""A smoothness denominator (m/s + m/s²) at or below this is an exact match (see `smoothness`)."""


def _reciprocal(denominator: NDArray[np.float64], exact_tol: float) -> NDArray[np.float64]:
    if not (math.isfinite(exact_tol) and exact_tol >= 0):
        raise ConfigError(f"exact_tol must be 0 or more (m/s + m/s²), got {exact_tol!r}")
    exact = denominator <= exact_tol
    return np.where(exact, np.inf, 1.0 / np.where(exact, 1.0, denominator))


def smoothness(
    pred: ArrayLike, truth: ArrayLike, dt_s: float = DT_S, *, exact_tol: float = EXACT_TOLERANCE
) -> float:
    """Smoothness (SPEC §6) of a trajectory (n, 3) m against the truth (n, 3) m, n >= 3:
    1 / (mean_i |s_i - ŝ_i| + mean_i |a_i - â_i|), speeds s_i = |p_{i+1} - p_i| / dt (n - 1
    of them, m/s) and signed accelerations along the path a_i = (s_{i+1} - s_i) / dt (n - 2,
    m/s²). Higher is better, in s/m.

    A prediction whose speeds and accelerations match the truth's (a copy, a shifted or
    turned copy) has a zero denominator, or one of rounding noise (1e-12 for a shifted copy
    in float64), which would read as 1e12: a denominator at or below `exact_tol` (default
    1e-6 m/s + m/s², far below any real prediction's error) is an exact match and gives
    `math.inf`. `mean_interval` leaves infinite values out of the mean and counts them
    (`Interval.n_left_out`), so one perfect window cannot poison a table."""
    q = _trajectory("pred", pred)
    p = _trajectory("truth", truth)
    _same_steps(q[None], p)
    return float(_reciprocal(_smoothness_denominator(q[None], p, dt_s), exact_tol)[0])


def smoothness_of_samples(
    preds: ArrayLike, truth: ArrayLike, dt_s: float = DT_S, *, exact_tol: float = EXACT_TOLERANCE
) -> float:
    """The mean over samples (K, n, 3) of each one's `smoothness` against the truth (n, 3), as
    SPEC §6 averages it: infinite when any sample is an exact match in speed and acceleration
    (see `smoothness`)."""
    q = _samples("preds", preds)
    p = _trajectory("truth", truth)
    _same_steps(q, p)
    return float(_reciprocal(_smoothness_denominator(q, p, dt_s), exact_tol).mean())


# ----------------------------------------------------------------------------- best of N
def displacement_errors(preds: ArrayLike, truth: ArrayLike) -> NDArray[np.float64]:
    """(K, n) 3-D distances (m) of samples (K, n, 3) from the truth (n, 3) at each step."""
    q = _samples("preds", preds)
    p = _trajectory("truth", truth)
    _same_steps(q, p)
    out: NDArray[np.float64] = np.linalg.norm(q - p[None], axis=-1)
    return out


def ade(pred: ArrayLike, truth: ArrayLike) -> float:
    """Average displacement error (m): mean over steps of |q_i - p_i| (3-D), (n, 3) each."""
    q = _trajectory("pred", pred)
    return float(displacement_errors(q[None], truth)[0].mean())


def fde(pred: ArrayLike, truth: ArrayLike) -> float:
    """Final displacement error (m): |q_n - p_n| (3-D) of trajectories (n, 3)."""
    q = _trajectory("pred", pred)
    return float(displacement_errors(q[None], truth)[0, -1])


def min_ade(preds: ArrayLike, truth: ArrayLike) -> float:
    """Best of N (minADE-N, m): the least ADE over samples (K, n, 3) against the truth (n, 3)."""
    return float(displacement_errors(preds, truth).mean(axis=1).min())


def min_fde(preds: ArrayLike, truth: ArrayLike) -> float:
    """minFDE-N (m): the least final displacement over samples (K, n, 3) (each sample's own
    final step; not necessarily the best-ADE sample, see `fde_of_best_ade`)."""
    return float(displacement_errors(preds, truth)[:, -1].min())


def best_of_1(preds: ArrayLike, truth: ArrayLike) -> float:
    """Best of 1 (m): the ADE of the first sample of (K, n, 3), as SPEC §6 defines it (a
    deterministic model's one prediction is K = 1)."""
    return float(displacement_errors(preds, truth)[0].mean())


def fde_of_best_ade(preds: ArrayLike, truth: ArrayLike) -> float:
    """The final displacement (m) of the sample with the least ADE (the first of equal ones)."""
    err = displacement_errors(preds, truth)
    return float(err[int(err.mean(axis=1).argmin()), -1])


def per_step_error_of_best(preds: ArrayLike, truth: ArrayLike) -> NDArray[np.float64]:
    """(n,) displacement (m) at each future step of the best-ADE sample (for error-vs-horizon
    plots; its mean is `min_ade`)."""
    err = displacement_errors(preds, truth)
    out: NDArray[np.float64] = err[int(err.mean(axis=1).argmin())]
    return out


# ----------------------------------------------------------------------------- one window
@dataclass(frozen=True)
class WindowMetrics:
    """The metrics of one window: collision-free scores (steps, 0..n-1) averaged over samples
    and of the truth, smoothness (s/m, may be inf, see `smoothness`), best of 1 and of K, minFDE
    and the best-ADE sample's FDE (m), and K."""

    collision_free: float
    collision_free_truth: int
    smoothness: float
    best_of_1: float
    best_of_k: float
    min_fde: float
    fde_of_best_ade: float
    samples: int


def window_metrics(
    preds: ArrayLike,
    truth: ArrayLike,
    panorama: ArrayLike,
    *,
    dt_s: float = DT_S,
    radius_m: float = RADIUS_M,
    k: int = K_NEAREST,
    min_hits: int = MIN_HITS,
    classes: Collection[int] = COLLISION_CLASSES,
    exact_tol: float = EXACT_TOLERANCE,
) -> WindowMetrics:
    """Every SPEC §6 metric of samples (K, n, 3) m against the truth (n, 3) m, both in E(t),
    and the panorama (5, 180, 360) uint8 of t: the KD-tree is built once for the samples and
    the truth."""
    q = _samples("preds", preds)
    p = _trajectory("truth", truth)
    _same_steps(q, p)
    tree = collision_tree(panorama, classes)
    scores = first_collisions(
        np.concatenate([q, p[None]]), tree, radius_m=radius_m, k=k, min_hits=min_hits
    )
    err = np.linalg.norm(q - p[None], axis=-1)
    ades = err.mean(axis=1)
    return WindowMetrics(
        collision_free=float(scores[:-1].mean()),
        collision_free_truth=int(scores[-1]),
        smoothness=smoothness_of_samples(q, p, dt_s, exact_tol=exact_tol),
        best_of_1=float(ades[0]),
        best_of_k=float(ades.min()),
        min_fde=float(err[:, -1].min()),
        fde_of_best_ade=float(err[int(ades.argmin()), -1]),
        samples=int(q.shape[0]),
    )


# ----------------------------------------------------------------------------- intervals
@dataclass(frozen=True)
class Interval:
    """A mean over windows with its two-sided interval: `low` .. `high` at `confidence`; `n`
    the finite values used, `n_left_out` the NaN and infinite ones left out (an exact-copy
    smoothness, say). `low` and `high` are NaN with fewer than 2 values."""

    mean: float
    low: float
    high: float
    n: int
    n_left_out: int
    confidence: float
    method: str

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def mean_interval(
    values: ArrayLike,
    *,
    confidence: float = 0.95,
    method: Literal["normal", "bootstrap"] = "normal",
    n_boot: int = 2000,
    seed: int = 0,
) -> Interval:
    """The mean of per-window values (N,) with a `confidence` interval.

    "normal": mean ± z · s / sqrt(n), z the normal quantile (1.96 at 95%), s the sample
    standard deviation (ddof 1). "bootstrap": the percentile interval of the means of
    `n_boot` resamples with replacement, drawn from `numpy.random.default_rng(seed)`
    (deterministic in the seed). Non-finite values are left out and counted. Windows at
    stride 1 overlap and are correlated, so either interval is narrower than one over
    independent windows would be: read it as the spread of this evaluation, not of the
    population."""
    v = np.asarray(values, np.float64).ravel()
    if not 0 < confidence < 1:
        raise ConfigError(f"confidence must lie strictly between 0 and 1, got {confidence!r}")
    if method not in ("normal", "bootstrap"):
        raise ConfigError(f"method must be 'normal' or 'bootstrap', got {method!r}")
    if method == "bootstrap" and n_boot < 1:
        raise ConfigError(f"n_boot must be 1 or more, got {n_boot!r}")
    finite = v[np.isfinite(v)]
    n, left_out = int(finite.size), int(v.size - finite.size)
    mean = float(finite.mean()) if n else math.nan
    low = high = math.nan
    if n >= 2 and method == "normal":
        half = float(norm.ppf(0.5 + confidence / 2)) * float(finite.std(ddof=1)) / math.sqrt(n)
        low, high = mean - half, mean + half
    elif n >= 2:
        rng = np.random.default_rng(seed)
        means = finite[rng.integers(0, n, size=(n_boot, n))].mean(axis=1)
        tail = (1 - confidence) / 2 * 100
        low, high = (float(x) for x in np.percentile(means, [tail, 100 - tail]))
    return Interval(mean, low, high, n, left_out, confidence, method)


# ----------------------------------------------------------------------------- forks
def _to_polyline(name: str, value: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(value, np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < 2:
        raise ShapeError(
            f"{name} must be an (m, 3) polyline in metres with m >= 2 vertices, its first "
            f"the fork, got shape {arr.shape}"
        )
    _finite(name, arr)
    return arr


def _distance_along(
    points: NDArray[np.float64], line: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Distance (K,) m of points (K, D) from a polyline (m, D), and the arc length (K,) m from
    the polyline's first vertex to the nearest point on it."""
    a, b = line[:-1], line[1:]
    ab = b - a
    length = np.linalg.norm(ab, axis=1)
    t = np.einsum("kmd,md->km", points[:, None, :] - a[None], ab) / np.maximum(length**2, 1e-18)
    t = np.clip(t, 0.0, 1.0)
    nearest = a[None] + t[..., None] * ab[None]
    dist = np.linalg.norm(points[:, None, :] - nearest, axis=-1)
    seg = dist.argmin(axis=1)
    rows = np.arange(len(points))
    start = np.r_[0.0, np.cumsum(length)][:-1]
    return dist[rows, seg], start[seg] + t[rows, seg] * length[seg]


def branch_assignments(
    preds: ArrayLike,
    branches: Sequence[ArrayLike],
    *,
    tolerance_m: float = 1.0,
    min_progress_m: float = 1.0,
    planar: bool = True,
) -> NDArray[np.int64]:
    """(K,) int64: the branch each sample (K, n, 3) follows, -1 for none.

    branches: polylines (m, 3) m in the samples' frame, each starting at the fork (its first
    vertex the junction) and running along its branch. A sample follows branch j when its
    last position
      - lies within `tolerance_m` of branch j's polyline,
      - projects onto it at least `min_progress_m` past the fork (so a sample that stops short
        of the junction, where every branch meets, follows none), and
      - is strictly nearer branch j than any other branch.
    The endpoint decides, not every step: what a sample does on the way (cutting a corner, a
    wobble) does not unmake the choice it ends in; going through walls is the collision
    score's business. `planar`: distances on the horizontal plane (x, y), as branches are
    floor-plan lines and torso height varies; False: in 3-D."""
    q = _samples("preds", preds)
    if not (math.isfinite(tolerance_m) and tolerance_m > 0):
        raise ConfigError(f"tolerance_m must be a positive number of metres, got {tolerance_m!r}")
    if not (math.isfinite(min_progress_m) and min_progress_m >= 0):
        raise ConfigError(f"min_progress_m must be 0 or more metres, got {min_progress_m!r}")
    lines = [_to_polyline(f"branches[{j}]", b) for j, b in enumerate(branches)]
    if not lines:
        raise ShapeError("branches is empty; give at least one (m, 3) polyline a branch")
    dims = 2 if planar else 3
    end = q[:, -1, :dims]
    dist = np.empty((len(lines), len(end)))
    along = np.empty_like(dist)
    for j, line in enumerate(lines):
        dist[j], along[j] = _distance_along(end, line[:, :dims])
    ok = (dist <= tolerance_m) & (along >= min_progress_m)
    best = dist.argmin(axis=0)
    cols = np.arange(len(end))
    unique = (dist == dist[best, cols]).sum(axis=0) == 1
    return np.where(ok[best, cols] & unique, best, -1).astype(np.int64)


def branch_coverage(
    preds: ArrayLike,
    branches: Sequence[ArrayLike],
    taken: int,
    *,
    tolerance_m: float = 1.0,
    min_progress_m: float = 1.0,
    planar: bool = True,
) -> tuple[bool, bool]:
    """(covers_taken, covers_all) of samples (K, n, 3) at a fork: whether some sample follows
    the branch the wearer took (index `taken` into `branches`), and whether every branch is
    followed by some sample. "Follows" is `branch_assignments`'s."""
    if not 0 <= taken < len(branches):
        raise ConfigError(f"taken must index one of the {len(branches)} branches, got {taken!r}")
    got = branch_assignments(
        preds, branches, tolerance_m=tolerance_m, min_progress_m=min_progress_m, planar=planar
    )
    followed = set(got[got >= 0].tolist())
    return taken in followed, len(followed) == len(branches)
