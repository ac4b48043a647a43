"""The wearer: walks the world's route like a person, at the pose stream's rate.

Speed 1.0-1.6 m/s varying along the way, slower in turns (lateral acceleration bounded) and on
stairs, pauses now and then, smooth starts and stops (bounded acceleration); a gait bob of a
few centimetres at about 2 Hz and a sway at half that; the torso rides the floor height, so
stairs are climbed step by step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import gaussian_filter1d

from .world import STAIRS, World

TORSO_HEIGHT_M = 1.25
DS_M = 0.05
CLEARANCE_M = 0.4
"""The walker's centre keeps this far from walls and things (a body is about 0.25 m wide)."""


@dataclass(frozen=True)
class Walk:
    """Body poses at the pose rate: t_s (N,), position_m (N, 3) in the world, yaw_rad (N,),
    speed_mps (N,), gait_phase_rad (N,); pauses as (start_s, duration_s)."""

    t_s: NDArray[np.float64]
    position_m: NDArray[np.float64]
    yaw_rad: NDArray[np.float64]
    roll_rad: NDArray[np.float64]
    speed_mps: NDArray[np.float64]
    gait_phase_rad: NDArray[np.float64]
    pauses: list[tuple[float, float]]


def _resample(path: NDArray[np.float64], ds: float) -> NDArray[np.float64]:
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    keep = np.r_[True, seg > 1e-9]
    s, path = s[keep], path[keep]
    q = np.arange(0.0, s[-1], ds)
    return np.stack([np.interp(q, s, path[:, 0]), np.interp(q, s, path[:, 1])], axis=1)


def _keep_clear(world: World, path: NDArray[np.float64], min_m: float) -> NDArray[np.float64]:
    """Push path points that come closer than `min_m` to anything solid away from it, along
    the distance field's gradient; smoothed turns can cut a corner otherwise."""
    world.clearance_m(path[:1])  # builds the field
    field = world._clearance
    assert field is not None
    grads = np.gradient(field)
    gy, gx = np.asarray(grads[0]), np.asarray(grads[1])
    out = path.copy()
    for _ in range(40):
        c = world.clearance_m(out)
        close = c < min_m
        if not close.any():
            break
        r, col = world.cell_of(out[close])
        g = np.stack([gx[r, col], gy[r, col]], axis=1)
        norm = np.linalg.norm(g, axis=1, keepdims=True)
        out[close] += g / np.maximum(norm, 1e-9) * np.minimum(min_m - c[close], 0.05)[:, None]
        out = np.stack([gaussian_filter1d(out[:, k], 2.0, mode="nearest") for k in range(2)], 1)
    return out


def plan_walk(
    world: World,
    duration_s: float,
    pose_hz: float,
    rng: np.random.Generator,
    pauses_per_100m: float = 1.5,
) -> Walk:
    """A walk along `world.route` lasting `duration_s`, sampled at `pose_hz`."""
    path = _resample(world.route, DS_M)
    sigma = 0.7 / DS_M
    path = _resample(
        np.stack([gaussian_filter1d(path[:, k], sigma, mode="nearest") for k in range(2)], axis=1),
        DS_M,
    )
    path = _resample(_keep_clear(world, path, CLEARANCE_M), DS_M)
    n = path.shape[0]
    d = np.gradient(path, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    curvature = np.abs(np.gradient(heading)) / DS_M
    s = np.arange(n) * DS_M

    v0 = float(rng.uniform(1.15, 1.45))
    wave = 1.0 + 0.1 * np.sin(2 * np.pi * s / rng.uniform(20, 40) + rng.uniform(0, 2 * np.pi))
    v = np.clip(v0 * wave, 1.0, 1.6)
    v = np.minimum(v, np.sqrt(0.45 / np.maximum(curvature, 1e-6)))  # lateral acc <= 0.45 m/s2
    on_stairs = world.kind[world.cell_of(path)] == STAIRS
    near_stairs = np.convolve(on_stairs.astype(float), np.ones(int(1.5 / DS_M)), "same") > 0
    v = np.where(near_stairs, np.minimum(v, 0.65), v)
    # pauses: stand still for a while at a few places
    n_pause = rng.poisson(pauses_per_100m * s[-1] / 100.0)
    pause_idx = (
        np.sort(rng.integers(int(8 / DS_M), max(int(8 / DS_M) + 1, n - int(8 / DS_M)), n_pause))
        if n > int(16 / DS_M)
        else np.zeros(0, int)
    )
    pause_len = rng.uniform(1.0, 3.0, pause_idx.size)
    v[0] = 0.0
    v[pause_idx] = 0.0
    acc, dec = 0.5, 0.7
    for i in range(1, n):  # accelerate
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2 * acc * DS_M))
    for i in range(n - 2, -1, -1):  # decelerate
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * dec * DS_M))
    v_mid = np.maximum((v[1:] + v[:-1]) / 2, 0.02)
    dt = DS_M / v_mid
    extra = np.zeros(n)
    extra[pause_idx] = pause_len
    t_path = np.r_[0.0, np.cumsum(dt)] + np.cumsum(extra)
    if t_path[-1] < duration_s:
        raise ValueError(
            f"the route lasts {t_path[-1]:.1f} s, shorter than the {duration_s:.1f} s asked for"
        )
    t = np.arange(0.0, duration_s + 1e-9, 1.0 / pose_hz)
    # position along the path at each time (pauses hold it)
    s_t = np.interp(t, t_path, s)
    xy = np.stack([np.interp(s_t, s, path[:, 0]), np.interp(s_t, s, path[:, 1])], axis=1)
    yaw = np.interp(s_t, s, heading)
    speed = np.gradient(s_t, t)
    # gait: frequency with speed, amplitude fades when standing
    freq = np.where(speed > 0.2, 1.75 + 0.45 * (speed - 1.3), 0.0)
    phase = np.cumsum(2 * np.pi * freq / pose_hz)
    amp = np.clip(speed / 1.3, 0.0, 1.2)
    bob = 0.025 * amp * np.cos(phase)
    sway = 0.015 * amp * np.sin(phase / 2)
    left = np.stack([-np.sin(yaw), np.cos(yaw)], axis=1)
    xy = xy + left * sway[:, None]
    yaw = yaw + np.radians(2.0) * amp * np.sin(phase / 2)
    roll = np.radians(1.5) * amp * np.sin(phase / 2)
    floor = world.floor_height(xy).astype(np.float64)
    floor = gaussian_filter1d(floor, sigma=0.25 * pose_hz, mode="nearest")
    z = floor + TORSO_HEIGHT_M + bob
    starts = [float(np.interp(s[i], s, t_path) - pause_len[k]) for k, i in enumerate(pause_idx)]
    return Walk(
        t,
        np.column_stack([xy, z]),
        yaw,
        roll,
        speed,
        phase,
        [(a, float(b)) for a, b in zip(starts, pause_len, strict=True) if a < duration_s],
    )
