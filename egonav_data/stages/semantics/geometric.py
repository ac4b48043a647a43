"""Classes from depth and gravity alone, for recordings without a model or ground truth.

From each keyframe's depth and pose: world points, surface normals, and the ground level
(the lowest broad horizontal surface below the camera). Then: floor is horizontal surface at
ground level; stair is horizontal surface at a step's height (a multiple of about 16 cm) above
or below it; wall is near-vertical surface that belongs to something taller than 1.6 m above
the ground; obstacle is other surface standing on the floor (vertical but lower, or horizontal
off the step heights, like a bench's seat); terrain is ground-level surface whose height is
rough over a few centimetres; the rest is other (ceilings, far and invalid pixels).

It cannot see what only appearance tells: doors (a closed door is a wall to it), people (an
obstacle to it), grass that is flat (floor to it), painted lines.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from .base import Keyframe

FLOOR, STAIR, DOOR, WALL, OBSTACLE, HUMAN, TERRAIN, OTHER = range(8)
STEP_M = 0.16


class GeometricSegmenter:
    """`work_width`: keyframes wider than this are labelled at about that width (every n-th
    row and column) and the labels scaled back up; the classes are coarse shapes, and it
    makes an 848x480 keyframe four times cheaper."""

    name = "geometric"

    def __init__(
        self,
        floor_tolerance_m: float = 0.07,
        wall_height_m: float = 1.6,
        rough_m: float = 0.025,
        work_width: int = 424,
    ) -> None:
        self.floor_tolerance_m = floor_tolerance_m
        self.wall_height_m = wall_height_m
        self.rough_m = rough_m
        self.work_width = work_width

    def __call__(self, keyframe: Keyframe) -> NDArray[np.uint8]:
        kf = keyframe
        full = kf.depth_m.astype(np.float32)
        h_full, w_full = full.shape
        s = max(1, round(w_full / self.work_width))
        raw = np.ascontiguousarray(full[::s, ::s])
        if s > 1:  # a block's first valid depth, so that holes do not grow
            h, w = raw.shape
            for dy in range(s):
                for dx in range(s):
                    alt = full[dy::s, dx::s][:h, :w]
                    hole = raw[: alt.shape[0], : alt.shape[1]] <= 0
                    raw[: alt.shape[0], : alt.shape[1]][hole] = alt[hole]
        labels = self._label(raw, kf, s)
        if s > 1:
            labels = np.repeat(np.repeat(labels, s, axis=0), s, axis=1)[:h_full, :w_full]
            labels[full <= 0] = OTHER
        return labels

    def _label(self, raw: NDArray[np.float32], kf: Keyframe, s: int) -> NDArray[np.uint8]:
        """Labels of the depth image `raw`, every s-th pixel of the keyframe's."""
        h, w = raw.shape
        valid = raw > 0
        out = np.full((h, w), OTHER, np.uint8)
        if valid.sum() < 10:
            return out
        # stereo noise grows with depth squared: smooth before taking normals
        d = cv2.medianBlur(raw, 5 if s == 1 else 3)
        d = np.where(valid & (d > 0), d, raw)
        cam = kf.camera
        rx = ((np.arange(w, dtype=np.float32) * s - cam.cx) / cam.fx)[None, :]
        ry = ((np.arange(h, dtype=np.float32) * s - cam.cy) / cam.fy)[:, None]
        r = kf.t_world_camera[:3, :3].astype(np.float32)
        tw = kf.t_world_camera[:3, 3]
        # world points, one (h, w) plane an axis; invalid pixels NaN
        xc, yc = rx * d, ry * d
        p = [r[i, 0] * xc + r[i, 1] * yc + r[i, 2] * d for i in range(3)]
        nan = np.float32(np.nan)
        for c in p:
            c[~valid] = nan
        # normals from neighbours about two keyframe pixels away, in the world frame
        g = max(1, 2 // s)
        du = [np.zeros_like(c) for c in p]
        dv = [np.zeros_like(c) for c in p]
        for c, a, b in zip(p, du, dv, strict=True):
            a[:, g:-g] = c[:, 2 * g :] - c[:, : -2 * g]
            b[g:-g] = c[2 * g :] - c[: -2 * g]
        nx = du[1] * dv[2] - du[2] * dv[1]
        ny = du[2] * dv[0] - du[0] * dv[2]
        nz = du[0] * dv[1] - du[1] * dv[0]
        norm = np.sqrt(nx * nx + ny * ny + nz * nz)
        with np.errstate(invalid="ignore", divide="ignore"):
            nz = np.abs(nz) / norm
        ok = valid & np.isfinite(nz)
        horizontal = ok & (nz > 0.8)
        vertical = ok & (nz < 0.45)
        z = p[2] + np.float32(tw[2])
        cam_z = float(tw[2])
        below = horizontal & (z < cam_z - 0.4)
        ground = float(np.percentile(z[below], 20)) if below.sum() > 50 / s**2 else cam_z - 1.4
        rel = z - np.float32(ground)
        # roughness: spread of height over a 5x5 (keyframe pixels) patch of ground surface
        zz = np.where(ok, rel, 0.0).astype(np.float32)
        k = max(3, (5 // s) | 1)
        mean = cv2.blur(zz, (k, k))
        sq = cv2.blur(zz * zz, (k, k))
        noise = d * d * np.float32(0.08 / (cam.fx * 0.095))  # stereo depth noise (1 sigma)
        rough = np.sqrt(np.maximum(sq - mean * mean, 0)) > self.rough_m + 3 * noise
        at_ground = ok & (np.abs(rel) < self.floor_tolerance_m)
        out[at_ground & horizontal] = FLOOR
        out[at_ground & rough & ~vertical] = TERRAIN
        steps = np.round(rel / STEP_M)
        on_step = (
            horizontal
            & ~at_ground
            & (np.abs(rel - steps * STEP_M) < 0.035)
            & (np.abs(steps) >= 1)
            & (np.abs(steps) <= 10)
            & (z < cam_z - 0.3)
        )
        out[on_step] = STAIR
        # vertical surface: a wall where its place on the ground holds something tall
        xy = (p[0] + np.float32(tw[0]), p[1] + np.float32(tw[1]))
        tall = _tall_cells(xy, rel, vertical, self.wall_height_m)
        out[vertical & tall] = WALL
        standing = (
            ok
            & ~at_ground
            & (rel > -0.05)
            & (rel < self.wall_height_m)
            & (out == OTHER)
            & ~(horizontal & (z > cam_z))
        )
        out[standing] = OBSTACLE
        out[vertical & ~tall & (rel < self.wall_height_m)] = OBSTACLE
        return out


def _tall_cells(
    xy: tuple[NDArray[np.float32], NDArray[np.float32]],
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
    cx = np.floor(xy[0].reshape(-1)[idx] / cell_m).astype(np.int64)
    cy = np.floor(xy[1].reshape(-1)[idx] / cell_m).astype(np.int64)
    cx -= cx.min()
    cy -= cy.min()
    # a dense grid over the keyframe's extent (10 m range: at most ~80x80 cells a side)
    cell = cx * (int(cy.max()) + 1) + cy
    top = np.full(int(cell.max()) + 1, -np.inf, np.float32)
    np.maximum.at(top, cell, rel.reshape(-1)[idx])
    out.reshape(-1)[idx] = top[cell] > height_m
    return out
