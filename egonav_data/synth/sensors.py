"""The rig's sensors: a D455-like RGB-D camera ray-cast through the world, with a stereo
camera's depth noise, holes and flying pixels, and a T265-like odometry with optional drift."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import open3d as o3d
from numpy.typing import NDArray

from .world import (
    HUMAN,
    M_CEILING,
    M_CLOTH,
    M_DIRT,
    M_DOOR,
    M_GRASS,
    M_PAVING,
    M_STEP,
    M_TILE,
    M_WALL,
    OTHER,
    World,
    _box_corners_2d,
    _boxes_to_mesh,
    build_mesh,
)

D455_HFOV_DEG = 90.0
STEREO_BASELINE_M = 0.095
SUBPIXEL_PX = 0.08
D455_NATIVE = (848, 480)
"""The depth camera matches stereo at this size (the D455's full 848x480), whatever size the
synthetic images are rendered at: a smaller image stands in for the native one at less
cost, not for a worse camera, so its depth noise is the native one's."""
MAX_RANGE_M = 20.0


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics (pixel centres at integer coordinates, as the ingest assumes)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def d455(cls, width: int, height: int) -> Camera:
        f = (width / 2) / math.tan(math.radians(D455_HFOV_DEG) / 2)
        return cls(width, height, f, f, (width - 1) / 2, (height - 1) / 2)


@dataclass(frozen=True)
class Frame:
    """One rendered view. rgb (H, W, 3) uint8; depth_m (H, W) float32 (0 none); labels (H, W)."""

    rgb: NDArray[np.uint8]
    depth_m: NDArray[np.float32]
    labels: NDArray[np.uint8]


class Renderer:
    """Casts rays into the world mesh with Open3D's RaycastingScene."""

    def __init__(self, world: World, camera: Camera, threads: int = 0) -> None:
        if world.mesh_faces.size == 0:
            build_mesh(world)
        self.world = world
        self.camera = camera
        self.threads = threads
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(world.mesh_vertices)  # type: ignore[call-overload]
        mesh.triangle.indices = o3d.core.Tensor(world.mesh_faces)  # type: ignore[call-overload]
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(mesh)
        u, v = np.meshgrid(
            np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64)
        )
        self._dirs_cam = np.stack(
            [(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], axis=-1
        ).reshape(-1, 3)

    def render(self, t_world_camera: NDArray[np.float64], t_s: float | None = None) -> Frame:
        """The clean view from a camera pose (4, 4), optical frame; at time `t_s` the people
        walking about are where they are then (without a time, they are left out)."""
        cam = self.camera
        dirs = self._dirs_cam @ t_world_camera[:3, :3].T
        origin = t_world_camera[:3, 3]
        rays = np.empty((dirs.shape[0], 6), np.float32)
        rays[:, :3] = origin
        rays[:, 3:] = dirs
        tensor = o3d.core.Tensor(rays)  # type: ignore[call-overload]
        hit = self.scene.cast_rays(tensor, nthreads=self.threads)
        t = hit["t_hit"].numpy()
        prim = hit["primitive_ids"].numpy()
        normals = hit["primitive_normals"].numpy()
        ok = np.isfinite(t) & (prim != o3d.t.geometry.RaycastingScene.INVALID_ID)
        pi = np.where(ok, prim, 0).astype(np.int64)
        face_class, face_material, face_color = (
            self.world.face_class,
            self.world.face_material,
            self.world.face_color,
        )
        if t_s is not None and self.world.movers:
            mv = self._movers_scene(t_s)
            hit2 = mv.cast_rays(tensor, nthreads=self.threads)
            t2 = hit2["t_hit"].numpy()
            closer = np.isfinite(t2) & (t2 < np.where(ok, t, np.inf))
            if closer.any():
                prim2 = hit2["primitive_ids"].numpy().astype(np.int64)
                n_static = face_class.size
                t = np.where(closer, t2, t)
                normals = np.where(closer[:, None], hit2["primitive_normals"].numpy(), normals)
                pi = np.where(closer, n_static + prim2, pi)
                ok = ok | closer
                k = 12 * len(self.world.movers)
                face_class = np.concatenate([face_class, np.full(k, HUMAN, np.uint8)])
                face_material = np.concatenate([face_material, np.full(k, M_CLOTH, np.uint8)])
                colors = np.repeat(
                    np.array([m.color for m in self.world.movers], np.uint8), 12, axis=0
                )
                face_color = np.concatenate([face_color, colors])
        labels = np.where(ok, face_class[pi], OTHER).astype(np.uint8)
        depth = np.where(ok & (t < MAX_RANGE_M), t, 0.0).astype(np.float32)
        points = origin + dirs * np.where(ok, t, 0.0)[:, None]
        rgb = _shade(face_color, face_material, pi, ok, points, normals, dirs, t)
        shape = (cam.height, cam.width)
        return Frame(rgb.reshape(*shape, 3), depth.reshape(shape), labels.reshape(shape))

    def _movers_scene(self, t_s: float) -> o3d.t.geometry.RaycastingScene:
        corners, z0, z1 = [], [], []
        for m in self.world.movers:
            (x, y), heading = m.position(t_s)
            corners.append(_box_corners_2d((x, y), m.size[0], m.size[1], heading))
            z0.append(m.z_m)
            z1.append(m.z_m + m.size[2])
        v, f = _boxes_to_mesh(np.array(corners), np.array(z0), np.array(z1))
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(v)  # type: ignore[call-overload]
        mesh.triangle.indices = o3d.core.Tensor(f)  # type: ignore[call-overload]
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(mesh)
        return scene


def _hash01(
    ix: NDArray[np.int64], iy: NDArray[np.int64], iz: NDArray[np.int64]
) -> NDArray[np.float64]:
    """A deterministic pseudo-random value in [0, 1) per integer lattice point."""
    h = (ix * 73856093) ^ (iy * 19349663) ^ (iz * 83492791)
    h = (h ^ (h >> 13)) * 1274126177
    return ((h ^ (h >> 16)) & 0xFFFF).astype(np.float64) / 65536.0


def _texture(mat: int, p: NDArray[np.float32], n: NDArray[np.float32]) -> NDArray[np.float32]:
    """Brightness factor of a material's texture at world points (K, 3), normals (K, 3)."""
    return np.asarray(_texture_f64(mat, p, n), np.float32)


def _texture_f64(mat: int, p: NDArray[np.float32], n: NDArray[np.float32]) -> NDArray[Any]:
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    fl = np.floor
    if mat == M_TILE:
        tile = (fl(x / 0.6) + fl(y / 0.6)) % 2 == 0
        grout = (np.abs(x / 0.6 - np.round(x / 0.6)) < 0.03) | (
            np.abs(y / 0.6 - np.round(y / 0.6)) < 0.03
        )
        return np.where(tile, 1.0, 0.86) * np.where(grout, 0.7, 1.0)
    if mat == M_PAVING:
        zero = np.zeros(x.shape, np.int64)
        return 0.85 + 0.25 * _hash01(
            fl(x / 0.4).astype(np.int64), fl(y / 0.25).astype(np.int64), zero
        )
    if mat == M_GRASS:
        return 0.7 + 0.55 * _hash01(
            fl(x / 0.03).astype(np.int64),
            fl(y / 0.03).astype(np.int64),
            fl(z / 0.03).astype(np.int64),
        )
    if mat == M_DIRT:
        zero = np.zeros(x.shape, np.int64)
        return 0.75 + 0.4 * _hash01(
            fl(x / 0.08).astype(np.int64), fl(y / 0.08).astype(np.int64), zero
        )
    if mat == M_WALL:
        panel = np.abs(((x + y) / 1.2) % 1.0 - 0.5) > 0.48
        return np.where(panel, 0.8, 1.0) * (0.95 + 0.05 * np.sin(z * 3.0))
    if mat == M_STEP:
        return np.where(np.abs(n[:, 2]) > 0.5, 1.0, 0.72)  # treads lit, risers darker
    if mat == M_DOOR:
        return 0.85 + 0.15 * np.sin((x + y) * 40.0)
    if mat == M_CEILING:
        lamp = (np.abs((x / 3.0) % 1.0 - 0.5) < 0.08) & (np.abs((y / 3.0) % 1.0 - 0.5) < 0.2)
        return np.where(lamp, 1.15, 0.9)
    if mat == M_CLOTH:
        return np.where(z - fl(z) > 0.5, 1.0, 0.75)
    return np.ones(x.shape, np.float32)


_LIGHT = np.array([0.35, 0.25, 0.9], np.float32) / np.float32(np.linalg.norm([0.35, 0.25, 0.9]))


def _shade(
    face_color: NDArray[np.uint8],
    face_material: NDArray[np.uint8],
    prim: NDArray[np.int64],
    ok: NDArray[np.bool_],
    p: NDArray[np.float64],
    n: NDArray[np.float32],
    dirs: NDArray[np.float64],
    t: NDArray[np.float32],
) -> NDArray[np.uint8]:
    """Class colour, a texture per material, Lambert shading and distance fog; sky where no hit.

    The hits are sorted by material (a stable sort of bytes), so that each material's texture
    reads one contiguous run of points: no boolean mask over every hit a material, the
    costliest part of a frame before."""
    out = np.empty((prim.shape[0], 3), np.float32)
    hit = np.flatnonzero(ok)
    every = hit.size == prim.shape[0]  # the usual case indoors: no gather at all
    if hit.size:
        ph = prim if every else prim[hit]
        mats = face_material[ph]
        order = np.argsort(mats, kind="stable")
        runs = mats[order]
        rows = order if every else hit[order]
        pts = np.take(p.astype(np.float32), rows, axis=0)
        normals = np.take(n, rows, axis=0)
        tex_sorted = np.empty(hit.size, np.float32)
        bounds = [0, *(np.flatnonzero(runs[1:] != runs[:-1]) + 1).tolist(), hit.size]
        for a, b in itertools.pairwise(bounds):
            tex_sorted[a:b] = _texture(int(runs[a]), pts[a:b], normals[a:b])
        tex = np.empty(hit.size, np.float32)
        tex[order] = tex_sorted
        lambert = 0.55 + 0.45 * np.abs((n if every else n[hit]) @ _LIGHT)
        fog = np.clip(1.0 - (t if every else t[hit]) / 45.0, 0.5, 1.0)
        shaded = np.take(face_color, ph, axis=0) * (tex * lambert * fog)[:, None]
        if every:
            out = shaded
        else:
            out[hit] = shaded
    if not every:
        miss = np.flatnonzero(~ok)
        d = dirs[miss]
        elev = (d[:, 2] / np.linalg.norm(d, axis=1)).astype(np.float32)
        out[miss] = np.stack([150 + 60 * elev, 185 + 40 * elev, 235 - 10 * elev], axis=1)
    return np.clip(out, 0, 255).astype(np.uint8)


class NoiseBank:
    """Standard-normal noise images drawn once and reused at random shifts: per-pixel noise
    for every frame at a fraction of the cost of drawing it anew."""

    def __init__(self, rng: np.random.Generator, shape: tuple[int, ...], count: int = 6) -> None:
        self.images = rng.standard_normal((count, *shape), dtype=np.float32)

    def draw(self, rng: np.random.Generator) -> NDArray[np.float32]:
        k = int(rng.integers(self.images.shape[0]))
        dy, dx = (int(v) for v in rng.integers(0, self.images.shape[1:3]))
        return np.roll(self.images[k], (dy, dx), axis=(0, 1))


@dataclass(frozen=True)
class DepthNoise:
    """A stereo camera's depth errors: noise growing with distance squared (that of the D455
    matching at its native 848 px width, at any rendered size), more holes far away, and
    depth smeared across edges ("flying pixels"), as a D455 makes them."""

    enabled: bool = True
    hole_start_m: float = 7.0
    hole_full_m: float = 16.0
    edge_jump_m: float = 0.25
    flying_share: float = 0.7


class SensorNoise:
    """The noise of one recording's camera, drawn from its own generator (same seed, same
    noise): depth errors per `DepthNoise` and a few grey levels of noise on colour."""

    def __init__(
        self, rng: np.random.Generator, camera: Camera, depth: DepthNoise, color_sigma: float = 2.0
    ) -> None:
        shape = (camera.height, camera.width)
        self.rng = rng
        self.camera = camera
        self.params = depth
        self.color_sigma = color_sigma
        self.normal = NoiseBank(rng, shape)
        self.uniform = NoiseBank(rng, shape)
        self.uniform.images = rng.random(self.uniform.images.shape, dtype=np.float32)

    def depth(self, depth_m: NDArray[np.float32]) -> NDArray[np.float32]:
        """Noisy depth (H, W) float32 m, 0 invalid, from the clean one."""
        import cv2

        cfg = self.params
        if not cfg.enabled:
            return depth_m.copy()
        d = depth_m
        valid = d > 0
        k = np.float32(SUBPIXEL_PX / (Camera.d455(*D455_NATIVE).fx * STEREO_BASELINE_M))
        noisy = d + self.normal.draw(self.rng) * (d * d * k)
        # flying pixels: next to a depth jump, values between the near and the far surface
        near = cv2.erode(np.where(valid, d, np.float32(1e3)), np.ones((5, 5), np.uint8))
        far = cv2.dilate(d, np.ones((5, 5), np.uint8))
        edge = valid & (far - near > cfg.edge_jump_m) & (near < 1e3)
        uniform = self.uniform.draw(self.rng)
        fly = edge & (uniform < cfg.flying_share)
        mix = np.roll(uniform, 7, axis=1)
        noisy = np.where(fly, near + mix * (far - near), noisy)
        # holes: far surfaces match badly
        p_hole = np.clip((d - cfg.hole_start_m) / (cfg.hole_full_m - cfg.hole_start_m), 0, 0.9)
        holes = np.roll(uniform, 13, axis=0) < p_hole
        return np.where(valid & ~holes & (noisy > 0.1), noisy, np.float32(0.0)).astype(np.float32)

    def color(self, rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
        noise = self.normal.draw(self.rng) * np.float32(self.color_sigma)
        return np.clip(rgb.astype(np.float32) + noise[:, :, None], 0, 255).astype(np.uint8)
