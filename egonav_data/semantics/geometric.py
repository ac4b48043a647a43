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
    name = "geometric"

    def __init__(
        self, floor_tolerance_m: float = 0.07, wall_height_m: float = 1.6, rough_m: float = 0.025
    ) -> None:
        self.floor_tolerance_m = floor_tolerance_m
        self.wall_height_m = wall_height_m
        self.rough_m = rough_m

    def __call__(self, keyframe: Keyframe) -> NDArray[np.uint8]:
        kf = keyframe
        raw = kf.depth_m.astype(np.float32)
        h, w = raw.shape
        valid = raw > 0
        # stereo noise grows with depth squared: smooth before taking normals
        d = cv2.medianBlur(raw, 5).astype(np.float64)
        d = np.where(valid & (d > 0), d, raw)
        out = np.full((h, w), OTHER, np.uint8)
        if valid.sum() < 10:
            return out
        cam = kf.camera
        v, u = np.mgrid[0:h, 0:w]
        pc = np.stack([(u - cam.cx) / cam.fx * d, (v - cam.cy) / cam.fy * d, d], axis=-1)
        p = pc @ kf.t_world_camera[:3, :3].T + kf.t_world_camera[:3, 3]
        p[~valid] = np.nan
        # normals from neighbours two pixels away, in the world frame
        du = np.zeros_like(p)
        dv = np.zeros_like(p)
        du[:, 2:-2] = p[:, 4:] - p[:, :-4]
        dv[2:-2] = p[4:] - p[:-4]
        n = np.cross(du, dv)
        norm = np.linalg.norm(n, axis=-1, keepdims=True)
        n = n / np.where(norm > 0, norm, np.nan)
        nz = np.abs(n[..., 2])
        ok = valid & np.isfinite(nz)
        horizontal = ok & (nz > 0.8)
        vertical = ok & (nz < 0.45)
        z = p[..., 2]
        cam_z = kf.t_world_camera[2, 3]
        below = horizontal & (z < cam_z - 0.4)
        ground = float(np.nanpercentile(z[below], 20)) if below.sum() > 50 else cam_z - 1.4
        rel = z - ground
        # roughness: spread of height over 5x5 pixels of ground-level surface
        zz = np.where(ok, rel, 0.0).astype(np.float32)
        mean = cv2.blur(zz, (5, 5))
        sq = cv2.blur(zz * zz, (5, 5))
        noise = d * d * (0.08 / (cam.fx * 0.095))  # a stereo camera's depth noise (1 sigma)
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
        tall = _tall_cells(p[..., :2], rel, vertical, self.wall_height_m)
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
    xy: NDArray[np.float64],
    rel: NDArray[np.float64],
    vertical: NDArray[np.bool_],
    height_m: float,
    cell_m: float = 0.25,
) -> NDArray[np.bool_]:
    """Per pixel: whether vertical surface in its 2-D cell rises above `height_m`."""
    out = np.zeros(vertical.shape, bool)
    idx = np.flatnonzero(vertical)
    if idx.size == 0:
        return out
    cells = np.floor(xy.reshape(-1, 2)[idx] / cell_m).astype(np.int64)
    keys = (cells[:, 0] + (1 << 31)) * (1 << 32) + (cells[:, 1] + (1 << 31))
    _, inverse = np.unique(keys, return_inverse=True)
    inverse = inverse.reshape(-1)
    top = np.full(inverse.max() + 1, -np.inf)
    np.maximum.at(top, inverse, rel.reshape(-1)[idx])
    out.reshape(-1)[idx] = top[inverse] > height_m
    return out
