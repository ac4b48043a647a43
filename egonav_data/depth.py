"""Depth images: registration into the colour camera, Canny cleanup (SPEC §3.2), PNG coding."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from .types import CameraIntrinsics


def clean_depth(
    depth_m: NDArray[np.float32],
    max_m: float = 10.0,
    low: int = 25,
    high: int = 32,
    dilate_px: int = 10,
) -> NDArray[np.float32]:
    """Invalidate (0) the pixels near depth discontinuities, as the reference pipeline.

    depth_m: (H, W) float32, m, 0 invalid. The depth, normalised to `max_m` as 8-bit, goes
    through Canny (`low`, `high`); the edges, dilated by a `dilate_px` square, become 0. A stereo
    camera smears depth across such edges ("flying pixels"); this removes them.
    """
    norm = (np.clip(depth_m / max_m, 0.0, 1.0) * 255.0).astype(np.uint8)
    edges = cv2.Canny(norm, low, high)
    if dilate_px > 0:
        edges = cv2.dilate(edges, np.ones((dilate_px, dilate_px), np.uint8))
    out = depth_m.copy()
    out[edges > 0] = 0.0
    return out


def register_depth(
    depth_m: NDArray[np.float32],
    depth_camera: CameraIntrinsics,
    color_camera: CameraIntrinsics,
    t_color_depth: NDArray[np.float64],
) -> NDArray[np.float32]:
    """Depth seen from the colour camera: (Hc, Wc) float32 m, nearest point per pixel, 0 empty.

    depth_m: (Hd, Wd) float32 in the depth camera; t_color_depth: (4, 4) T_Cc_Cd.
    """
    v, u = np.nonzero(depth_m > 0)
    z = depth_m[v, u].astype(np.float64)
    x = (u - depth_camera.cx) / depth_camera.fx * z
    y = (v - depth_camera.cy) / depth_camera.fy * z
    pts = t_color_depth[:3, :3] @ np.stack([x, y, z]) + t_color_depth[:3, 3:4]
    zc = pts[2]
    front = zc > 1e-6
    uc = np.floor(pts[0, front] / zc[front] * color_camera.fx + color_camera.cx + 0.5)
    vc = np.floor(pts[1, front] / zc[front] * color_camera.fy + color_camera.cy + 0.5)
    zc = zc[front]
    inside = (uc >= 0) & (uc < color_camera.width) & (vc >= 0) & (vc < color_camera.height)
    lin = (vc[inside] * color_camera.width + uc[inside]).astype(np.int64)
    zc = zc[inside]
    out = np.zeros(color_camera.height * color_camera.width, dtype=np.float32)
    if lin.size:
        order = np.lexsort((zc, lin))
        lin_s, z_s = lin[order], zc[order]
        first = np.r_[True, lin_s[1:] != lin_s[:-1]]
        out[lin_s[first]] = z_s[first]
    return out.reshape(color_camera.height, color_camera.width)


def encode_depth_png(depth_m: NDArray[np.float32]) -> bytes:
    """16-bit PNG in mm, 0 invalid; depth beyond 65.535 m is invalid too."""
    mm = np.round(depth_m.astype(np.float64) * 1000.0)
    mm[(mm > 65535) | ~np.isfinite(mm)] = 0
    ok, buf = cv2.imencode(".png", mm.astype(np.uint16), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise RuntimeError("OpenCV failed to encode a depth PNG")
    return buf.tobytes()


def decode_depth_png(data: bytes) -> NDArray[np.float32]:
    """(H, W) float32 m from `encode_depth_png`'s bytes."""
    mm = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if mm is None or mm.dtype != np.uint16:
        raise ValueError("depth_png_mm is not a 16-bit PNG")
    return (mm.astype(np.float32) / 1000.0).astype(np.float32)
