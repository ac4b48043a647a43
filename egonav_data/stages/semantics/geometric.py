"""Classes from depth and gravity alone, for recordings without a model or ground truth.

From each keyframe's depth and pose: points, surface normals, the up direction and the ground
level (the lowest broad horizontal surface well below the camera). Then: floor is horizontal
surface at ground level; stair is horizontal surface at a step's height (a multiple of about
16 cm) above or below it; wall is near-vertical surface that belongs to something taller than
`wall_height_m` above the ground; obstacle is other surface standing on the floor (vertical but
lower, or horizontal off the step heights, like a table top); terrain is ground-level surface
whose height is rough over a few centimetres; the rest is other (ceilings, invalid pixels).

Up: the dataset's world +Z, as ingest made it from the source's `world_up` (`--world-up -y` for
a Y-down source such as 7-Scenes; TUM RGB-D and our own recordings are Z up). That is a prior,
not the truth: a tracker's world is often levelled roughly or not at all (7-Scenes' world is its
first camera's, pitched down about 26 degrees), so each keyframe's up is refined from its own
surfaces: the direction, at most `max_tilt_deg` from +Z, that its horizontal-looking normals
are parallel to and its vertical-looking ones perpendicular to. A world up that is wrong by
more than that (a Y-down source ingested as Z up: ingest warns) is not repaired here.

Normals are taken at a scale depth noise cannot flip: the cross product of the mean points of
5x5 patches (invalid pixels left out) 2 work pixels either side, 8 keyframe pixels apart at
the 424 px work width, where the old neighbour differences 2 pixels apart took each of a
Kinect's quantisation steps (about 0.003 z^2) for a slope. It runs on the image grid with box
filters, no neighbour search, in a few milliseconds a keyframe; Open3D's KD-tree normals of a
quarter of those points, or one of its RANSAC plane fits, take several times that (docs/vm.md
has the figures). The up estimate reuses these normals, and the stairs and walls the same
levelled 2-D positions.

It cannot see what only appearance tells: doors (a closed door is a wall to it), people (an
obstacle to it), grass that is flat (floor to it), painted lines.
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

from .base import Keyframe

FLOOR, STAIR, DOOR, WALL, OBSTACLE, HUMAN, TERRAIN, OTHER = range(8)
STEP_M = 0.16
MAX_STEPS = 10
OBSTACLE_TOP_M = 2.0
"""Surface standing on the floor up to this height is an obstacle (what a walker can hit)."""
NORMAL_RADIUS_PX = 2
"""Normals from patch means this many work pixels either side (module doc); 1 and 3 to 4
were measured worse on 7-Scenes' hand labels and the synthetic walks."""
BORDER = cv2.BORDER_CONSTANT
DEPTH_NOISE_PER_M2 = 0.08 / (430.0 * 0.095)
"""One sigma of stereo depth noise over depth squared (1/m), for a D455-like camera (0.08 px
disparity, 9.5 cm baseline, 430 px focal length); a Kinect v1's quantisation step is of the
same size (about 0.003 z^2)."""


class GeometricSegmenter:
    """`work_width`: keyframes wider than this are labelled at about that width (every n-th
    row and column) and the labels scaled back up; the classes are coarse shapes, and it
    makes an 848x480 keyframe four times cheaper. `max_tilt_deg`: how far the keyframe's up
    may lie from the world's +Z (0 trusts +Z as it is)."""

    name = "geometric"

    def __init__(
        self,
        floor_tolerance_m: float = 0.07,
        wall_height_m: float = 1.2,
        rough_m: float = 0.025,
        work_width: int = 424,
        max_tilt_deg: float = 35.0,
    ) -> None:
        self.floor_tolerance_m = floor_tolerance_m
        self.wall_height_m = wall_height_m
        self.rough_m = rough_m
        self.work_width = work_width
        self.max_tilt_deg = max_tilt_deg

    def __call__(self, keyframe: Keyframe) -> NDArray[np.uint8]:
        kf = keyframe
        full = np.asarray(kf.depth_m, np.float32)
        h_full, w_full = full.shape
        s = max(1, round(w_full / self.work_width))
        raw = np.ascontiguousarray(full[::s, ::s])
        h, w = raw.shape
        for dy in range(s):  # a block's first valid depth, so that holes do not grow
            for dx in range(s):
                alt = full[dy::s, dx::s]
                a, b = alt.shape
                if (dy or dx) and a and b:
                    raw[:a, :b] = np.where(raw[:a, :b] > 0, raw[:a, :b], alt)
        labels = self._label(raw, kf, s)
        if s > 1:
            big = cv2.resize(labels, (w * s, h * s), interpolation=cv2.INTER_NEAREST)
            labels = np.asarray(big, np.uint8)[:h_full, :w_full]
            labels[full <= 0] = OTHER
        return labels

    def _label(self, raw: NDArray[np.float32], kf: Keyframe, s: int) -> NDArray[np.uint8]:
        """Labels of the depth image `raw`, every s-th pixel of the keyframe's."""
        h, w = raw.shape
        valid = raw > 0
        out = np.full((h, w), OTHER, np.uint8)
        if valid.sum() < 10:
            return out
        med = np.asarray(cv2.medianBlur(raw, 5 if s == 1 else 3), np.float32)
        d = np.where(valid & (med > 0), med, raw).astype(np.float32, copy=False)
        cam = kf.camera
        rx, ry = pixel_rays(w, h, s, cam.fx, cam.fy, cam.cx, cam.cy)
        xc, yc = rx * d, ry * d
        n, inv_norm, ok = patch_normals(xc, yc, d, valid, NORMAL_RADIUS_PX)
        r = kf.t_world_camera[:3, :3].astype(np.float64)
        t = kf.t_world_camera[:3, 3].astype(np.float64)
        up = self._up(n, inv_norm, ok, r)  # world frame
        uc = (r.T @ up).astype(np.float32)  # in the camera frame
        cam_h = float(up @ t)
        nu = np.abs(n[0] * uc[0] + n[1] * uc[1] + n[2] * uc[2]) * inv_norm
        horizontal = ok & (nu > 0.85)
        vertical = ok & (nu < 0.45)
        hgt = xc * uc[0] + yc * uc[1] + d * uc[2] + np.float32(cam_h)
        ground = _ground(hgt, horizontal, cam_h, max(12, h * w // 500))
        rel = hgt - np.float32(ground)
        noise = d * d * np.float32(DEPTH_NOISE_PER_M2 * 430.0 / cam.fx)
        # roughness: spread of height over a 5x5 (keyframe pixels) patch of ground surface
        zz = np.where(ok, rel, 0.0).astype(np.float32)
        k = max(3, (5 // s) | 1)
        mean = cv2.blur(zz, (k, k))
        sq = cv2.blur(zz * zz, (k, k))
        rough = np.sqrt(np.maximum(sq - mean * mean, 0)) > self.rough_m + 3 * noise
        at_ground = ok & (np.abs(rel) < self.floor_tolerance_m + 2 * noise)
        out[at_ground & horizontal] = FLOOR
        out[at_ground & rough & ~vertical] = TERRAIN
        # stair: horizontal surface at a step's height, one step from the ground or from
        # another step beside it (a flight, not a table or a seat at a step's height)
        e1 = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(up, e1)
        xy = _Plan(xc, yc, d, r.T @ e1, r.T @ e2, float(e1 @ t), float(e2 @ t))
        steps = np.round(rel / STEP_M)
        on_step = (
            horizontal
            & ~at_ground
            & (np.abs(rel - steps * STEP_M) < 0.035)
            & (np.abs(steps) >= 1)
            & (np.abs(steps) <= MAX_STEPS)
            & (hgt < cam_h - 0.3)
        )
        out[_flights(xy, steps, on_step)] = STAIR
        # vertical surface: a wall where its place on the ground holds something tall
        tall = _tall_cells(xy, rel, vertical, self.wall_height_m)
        out[vertical & tall] = WALL
        standing = (
            ok
            & ~at_ground
            & (rel > -0.05)
            & (rel < OBSTACLE_TOP_M)
            & (out == OTHER)
            & ~(horizontal & (hgt > cam_h))
        )
        out[standing] = OBSTACLE
        out[vertical & ~tall & (rel < OBSTACLE_TOP_M)] = OBSTACLE
        _fill_from_nearest(out, ok, valid)
        return out

    def _up(
        self,
        n: NDArray[np.float32],
        inv_norm: NDArray[np.float32],
        ok: NDArray[np.bool_],
        r: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """The keyframe's up (3,) in the world: +Z refined from its normals (module doc)."""
        prior = np.array([0.0, 0.0, 1.0])
        if self.max_tilt_deg <= 0:
            return prior
        step = max(1, int(math.sqrt(ok.size / 6000)))
        sub = ok[::step, ::step]
        if sub.sum() < 100:
            return prior
        scale = inv_norm[::step, ::step][sub]
        nw = np.stack([c[::step, ::step][sub] * scale for c in n], axis=1).astype(np.float64)
        nw = nw @ r.T
        up = prior
        for cone in (min(self.max_tilt_deg, c) for c in (90.0, 20.0, 10.0)):
            c = np.abs(nw @ up)
            hz = nw[c > math.cos(math.radians(cone))]
            vt = nw[c < math.sin(math.radians(cone))]
            m = 0.005 * np.outer(prior, prior)
            if len(hz) >= 50:
                m += hz.T @ hz / len(hz)
            if len(vt) >= 50:
                m -= vt.T @ vt / len(vt)
            new = np.linalg.eigh(m)[1][:, -1]
            new = new if new @ prior >= 0 else -new
            if new @ prior < math.cos(math.radians(self.max_tilt_deg)):
                break
            up = new
        return up


class _Plan:
    """Where pixels lie seen from above: their levelled 2-D world positions (m), computed
    for the pixels asked for only. x, y, z (H, W): camera-frame points; a1, a2: the two
    horizontal axes in the camera frame; o1, o2: the camera's position along them."""

    def __init__(
        self,
        x: NDArray[np.float32],
        y: NDArray[np.float32],
        z: NDArray[np.float32],
        a1: NDArray[np.float64],
        a2: NDArray[np.float64],
        o1: float,
        o2: float,
    ) -> None:
        self.points = (x.reshape(-1), y.reshape(-1), z.reshape(-1))
        self.axes = [[float(v) for v in (*a, o)] for a, o in ((a1, o1), (a2, o2))]

    def cells(
        self, idx: NDArray[np.intp], cell_m: float
    ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """The 2-D cells (from 0) of the flat pixel indices `idx`."""
        x, y, z = (c[idx] for c in self.points)
        out = []
        for a in self.axes:  # float32 throughout: a cell is 25 cm, rounding is micrometres
            c = x * (a[0] / cell_m) + y * (a[1] / cell_m) + z * (a[2] / cell_m) + a[3] / cell_m
            c = np.floor(c).astype(np.int64)
            out.append(c - c.min())
        return out[0], out[1]


def _fill_from_nearest(
    labels: NDArray[np.uint8], ok: NDArray[np.bool_], valid: NDArray[np.bool_]
) -> None:
    """Valid pixels without a normal (next to holes and edges, where a patch is mostly
    invalid) take the label of the nearest pixel with one, in place."""
    todo = valid & ~ok
    if not todo.any() or not ok.any():
        return
    _, nearest = cv2.distanceTransformWithLabels(
        (~ok).astype(np.uint8), cv2.DIST_L2, 3, labelType=cv2.DIST_LABEL_PIXEL
    )
    # the labels number the ok pixels in raster order, from 1
    labels[todo] = labels[ok][np.asarray(nearest[todo], np.int64) - 1]


@lru_cache(maxsize=8)
def pixel_rays(
    w: int, h: int, s: int, fx: float, fy: float, cx: float, cy: float
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Each work column's x / z (1, w) and row's y / z (h, 1) (every s-th keyframe pixel)."""
    rx = ((np.arange(w, dtype=np.float32) * s - cx) / fx)[None, :]
    ry = ((np.arange(h, dtype=np.float32) * s - cy) / fy)[:, None]
    rx.flags.writeable = ry.flags.writeable = False
    return rx, ry


def patch_normals(
    x: NDArray[np.float32],
    y: NDArray[np.float32],
    z: NDArray[np.float32],
    valid: NDArray[np.bool_],
    r: int,
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.bool_]]:
    """Normals (3, H, W) in the camera frame, either way round and not unit length, their
    inverse lengths (H, W), and where they hold: the cross product of the patch means r
    pixels right minus left and below minus above, with more than half of each of the four
    patches valid. x, y, z are 0 where not valid."""
    h, w = x.shape
    k = (2 * r + 1, 2 * r + 1)
    cnt = cv2.boxFilter(valid.astype(np.float32), -1, k, normalize=False, borderType=BORDER)
    inv = 1.0 / np.maximum(cnt, 1.0)
    mean = [cv2.boxFilter(c, -1, k, normalize=False, borderType=BORDER) * inv for c in (x, y, z)]
    i = slice(r, -r)
    du = [m[i, 2 * r :] - m[i, : -2 * r] for m in mean]  # the interior (H - 2r, W - 2r)
    dv = [m[2 * r :, i] - m[: -2 * r, i] for m in mean]
    n = np.zeros((3, h, w), np.float32)
    np.subtract(du[1] * dv[2], du[2] * dv[1], out=n[0, i, i])
    np.subtract(du[2] * dv[0], du[0] * dv[2], out=n[1, i, i])
    np.subtract(du[0] * dv[1], du[1] * dv[0], out=n[2, i, i])
    norm = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
    full = cnt > np.float32(0.5 * k[0] * k[1])
    ok = valid & (norm > 0)
    ok[i, i] &= full[i, 2 * r :] & full[i, : -2 * r] & full[2 * r :, i] & full[: -2 * r, i]
    return n, 1.0 / np.maximum(norm, np.float32(1e-12)), ok


def _ground(
    hgt: NDArray[np.float32], horizontal: NDArray[np.bool_], cam_h: float, min_px: int
) -> float:
    """The ground's height: the lowest broad level of horizontal surface more than 0.9 m
    below the camera (table tops and counters are less), or 1.4 m below the camera where
    there is too little of it. A level is broad when its 10 cm of height hold at least a
    fifth as much surface as the broadest one; its height is their median."""
    hs = hgt[horizontal & (hgt < cam_h - 0.9)]
    if hs.size < min_px:
        return cam_h - 1.4
    lo = max(float(hs.min()), cam_h - 4.0)
    cnt, edges = np.histogram(hs, np.arange(lo, cam_h - 0.9 + 0.02, 0.02))
    broad = np.convolve(cnt, np.ones(5), "same")
    first = int(np.argmax(broad >= max(min_px, 0.2 * broad.max())))
    peak = first + int(np.argmax(broad[first : first + 5]))
    at = hs[np.abs(hs - (edges[peak] + 0.01)) < 0.06]
    return float(np.median(at)) if at.size else float(edges[peak] + 0.01)


def _flights(
    xy: _Plan,
    steps: NDArray[np.float32],
    on_step: NDArray[np.bool_],
    cell_m: float = 0.4,
) -> NDArray[np.bool_]:
    """Of the pixels `on_step` (at `steps` step heights from the ground), those of a flight:
    one step up or down from the ground, or in a 2-D cell beside (3x3 cells) one of the
    flight a step nearer the ground."""
    idx = np.flatnonzero(on_step)
    out = np.zeros(on_step.shape, bool)
    if idx.size == 0:
        return out
    cx, cy = xy.cells(idx, cell_m)
    level = steps.reshape(-1)[idx].astype(np.int64)
    shape = (int(cx.max()) + 1, int(cy.max()) + 1)
    kernel = np.ones((3, 3), np.uint8)
    keep = np.zeros(idx.size, bool)
    for sign in (1, -1):
        reach = np.zeros(shape, np.uint8)
        for k in range(1, MAX_STEPS + 1):
            at = level == sign * k
            if not at.any():
                break
            here = np.zeros(shape, bool)
            here[cx[at], cy[at]] = True
            if k > 1:
                here &= np.asarray(cv2.dilate(reach, kernel)) > 0
            if not here.any():
                break
            keep[at] = here[cx[at], cy[at]]
            reach = here.astype(np.uint8)
    out.reshape(-1)[idx[keep]] = True
    return out


def _tall_cells(
    xy: _Plan,
    rel: NDArray[np.float32],
    vertical: NDArray[np.bool_],
    height_m: float,
    cell_m: float = 0.25,
) -> NDArray[np.bool_]:
    """Per pixel: whether vertical surface in its 2-D cell rises above `height_m`."""
    out = np.zeros(vertical.shape, bool)
    idx = np.flatnonzero(vertical)
    if idx.size == 0:
        return out
    cx, cy = xy.cells(idx, cell_m)
    # a dense grid over the keyframe's extent (10 m range: at most ~80x80 cells a side)
    tall = np.zeros((int(cx.max()) + 1, int(cy.max()) + 1), np.uint8)
    high = rel.reshape(-1)[idx] > height_m
    tall[cx[high], cy[high]] = 1
    out.reshape(-1)[idx] = tall[cx, cy] > 0
    return out
