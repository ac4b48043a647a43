"""Depth images: registration into the colour camera, Canny cleanup (SPEC §3.2), PNG coding."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from ..types import CameraIntrinsics


def clean_depth(
    depth_m: NDArray[np.float32],
    max_m: float = 10.0,
    low: int = 25,
    high: int = 32,
    dilate_px: int = 10,
    at_width: int = 0,
) -> NDArray[np.float32]:
    """Invalidate (0) the pixels near depth discontinuities, as the reference pipeline.

    depth_m: (H, W) float32, m, 0 invalid. The depth, normalised to `max_m` as 8-bit, goes
    through Canny (`low`, `high`); the edges, dilated by a `dilate_px` square, become 0. A stereo
    camera smears depth across such edges ("flying pixels"); this removes them.

    `at_width` above W: Canny and the dilation run on the 8-bit depth scaled up (linear) to
    `at_width` pixels across, and a pixel is cut where any part of it is an edge there. The
    thresholds are per pixel: at a coarse pitch the floor's own depth gradient reads as an
    edge from a few metres on, so an image of low resolution loses its far depth otherwise.
    """
    norm = (np.clip(depth_m / max_m, 0.0, 1.0) * 255.0).astype(np.uint8)
    h, w = norm.shape
    if at_width > w:
        size = (at_width, max(1, round(h * at_width / w)))
        norm = cv2.resize(norm, size, interpolation=cv2.INTER_LINEAR)
    edges = cv2.Canny(norm, low, high)
    if dilate_px > 0:
        edges = cv2.dilate(edges, np.ones((dilate_px, dilate_px), np.uint8))
    if edges.shape != (h, w):  # any edge in a pixel's area cuts it
        edges = cv2.resize(edges, (w, h), interpolation=cv2.INTER_AREA)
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

    depth_m: (Hd, Wd) float32 in the depth camera; t_color_depth: (4, 4) T_Cc_Cd. Each depth
    pixel is splatted over the colour pixels its footprint covers (both corners projected at
    its depth), so a colour camera of longer focal length gets no holes between samples.
    """
    v, u = np.nonzero(depth_m > 0)
    z = depth_m[v, u].astype(np.float64)

    def project(du: float, dv: float) -> tuple[NDArray[np.float64], ...]:
        x = (u + du - depth_camera.cx) / depth_camera.fx * z
        y = (v + dv - depth_camera.cy) / depth_camera.fy * z
        pts = t_color_depth[:3, :3] @ np.stack([x, y, z]) + t_color_depth[:3, 3:4]
        zc = np.maximum(pts[2], 1e-9)
        return (
            pts[0] / zc * color_camera.fx + color_camera.cx,
            pts[1] / zc * color_camera.fy + color_camera.cy,
            pts[2],
        )

    corners = [project(du, dv) for du in (-0.5, 0.5) for dv in (-0.5, 0.5)]
    uc, vc, zc = project(0.0, 0.0)
    eps = 0.02  # footprints of neighbours overlap a little: no cracks between them
    lo_u = np.ceil(np.minimum.reduce([c[0] for c in corners]) - eps)
    hi_u = np.floor(np.maximum.reduce([c[0] for c in corners]) + eps)
    lo_v = np.ceil(np.minimum.reduce([c[1] for c in corners]) - eps)
    hi_v = np.floor(np.maximum.reduce([c[1] for c in corners]) + eps)
    tiny_u, tiny_v = hi_u < lo_u, hi_v < lo_v  # footprint smaller than a pixel: nearest pixel
    lo_u[tiny_u] = hi_u[tiny_u] = np.round(uc[tiny_u])
    lo_v[tiny_v] = hi_v[tiny_v] = np.round(vc[tiny_v])
    span = int(
        min(4, max(1, np.max(hi_u - lo_u, initial=0) + 1, np.max(hi_v - lo_v, initial=0) + 1))
    )
    w, h = color_camera.width, color_camera.height
    lin_parts, z_parts = [], []
    front = zc > 1e-6
    for dv in range(span):
        for du in range(span):
            tu, tv = lo_u + du, lo_v + dv
            ok = front & (tu <= hi_u) & (tv <= hi_v) & (tu >= 0) & (tu < w) & (tv >= 0) & (tv < h)
            lin_parts.append((tv[ok] * w + tu[ok]).astype(np.int64))
            z_parts.append(zc[ok])
    lin = np.concatenate(lin_parts) if lin_parts else np.zeros(0, np.int64)
    zs = np.concatenate(z_parts) if z_parts else np.zeros(0)
    out = np.zeros(h * w, dtype=np.float32)
    if lin.size:
        order = np.lexsort((zs, lin))
        lin_s, z_s = lin[order], zs[order]
        first = np.r_[True, lin_s[1:] != lin_s[:-1]]
        out[lin_s[first]] = z_s[first]
    return out.reshape(h, w)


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
