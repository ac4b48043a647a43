"""A corridor world, a person walking down it, and the recording their sensors would make.

The scene is analytic (floor, two walls, boxes standing on the floor), rendered by ray casting
in numpy: depth, colour and class ids for every pixel. The walker weaves down the corridor at
human speed with a gait bob; the pose stream runs at 200 Hz, RGB-D at 15-30 Hz, with the topics
a RealSense D455 + T265 rig writes through realsense-ros.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ..errors import ConfigError
from ..writers import RecordingWriter

FLOOR, WALL, OBSTACLE, OTHER = 0, 3, 4, 7
ODOM_TOPIC = "/t265/odom/sample"
COLOR_TOPIC = "/camera/camera/color/image_raw"
COLOR_INFO_TOPIC = "/camera/camera/color/camera_info"
DEPTH_TOPIC = "/camera/camera/aligned_depth_to_color/image_raw"
DEPTH_INFO_TOPIC = "/camera/camera/aligned_depth_to_color/camera_info"
SEMANTIC_TOPIC = "/camera/camera/semantic/image_raw"
BODY_FRAME, CAMERA_LINK, OPTICAL_FRAME, WORLD_FRAME = (
    "base_link",
    "camera_link",
    "camera_color_optical_frame",
    "odom",
)
CAMERA_HEIGHT_ABOVE_BODY_M = 0.15
CAMERA_FORWARD_M = 0.10
CAMERA_PITCH_DOWN_DEG = 12.0
BODY_HEIGHT_M = 1.25


@dataclass(frozen=True)
class SynthSpec:
    """What to make. Rates in Hz, resolution in pixels, durations in s."""

    duration_s: float = 20.0
    width: int = 424
    height: int = 240
    rgbd_hz: float = 15.0
    pose_hz: float = 200.0
    seed: int = 0
    speed_mps: float = 1.3
    semantic: bool = True
    render_downscale: int = 1
    """Render at 1/n of the resolution and upscale (a fast preview quality for benchmarks)."""

    def __post_init__(self) -> None:
        if not (1 <= self.render_downscale <= 8):
            raise ConfigError(f"render_downscale must be in 1..8, got {self.render_downscale}")
        if not (0 < self.duration_s <= 3600):
            raise ConfigError(f"duration must be in (0, 3600] s, got {self.duration_s}")
        if not (16 <= self.width <= 4096 and 16 <= self.height <= 4096):
            raise ConfigError(f"resolution must be 16..4096 a side, got {self.width}x{self.height}")
        if not (1 <= self.rgbd_hz <= 90 and 10 <= self.pose_hz <= 1000):
            raise ConfigError(f"rates out of range: rgbd {self.rgbd_hz} Hz, pose {self.pose_hz} Hz")


@dataclass
class CorridorScene:
    """Floor z = 0, walls y = +-half_width, boxes (xmin, ymin, zmin, xmax, ymax, zmax)."""

    length_m: float
    half_width_m: float = 1.6
    boxes: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 6)))

    @classmethod
    def random(cls, length_m: float, rng: np.random.Generator) -> CorridorScene:
        boxes = []
        x = 4.0
        while x < length_m - 2:
            side = rng.choice([-1.0, 1.0])
            depth, width, height = (
                rng.uniform(0.3, 0.6),
                rng.uniform(0.4, 1.0),
                rng.uniform(0.5, 1.2),
            )
            y_in = 1.6 - depth
            y0, y1 = (y_in, 1.6) if side > 0 else (-1.6, -y_in)
            boxes.append((x, y0, 0.0, x + width, y1, height))
            x += rng.uniform(3.0, 7.0)
        return cls(length_m, 1.6, np.array(boxes, dtype=np.float64).reshape(-1, 6))

    def cast(
        self, origin: NDArray[np.float64], dirs: NDArray[np.float64], max_m: float = 30.0
    ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """Ray parameters t (N,) from one origin (3,) to the first hit (inf: none) and its class."""
        n = dirs.shape[0]
        d = np.where(np.abs(dirs) < 1e-12, 1e-12, dirs)
        inv = 1.0 / d
        t = np.full(n, np.inf)
        cls = np.full(n, OTHER, np.int64)
        candidates = [(-origin[2]) * inv[:, 2]]
        classes = [FLOOR]
        for wall_y in (self.half_width_m, -self.half_width_m):
            candidates.append((wall_y - origin[1]) * inv[:, 1])
            classes.append(WALL)
        for tc, c in zip(candidates, classes, strict=True):
            hit = (tc > 1e-6) & (tc < t)
            t[hit], cls[hit] = tc[hit], c
        near_x = (self.boxes[:, 3] > origin[0] - max_m) & (self.boxes[:, 0] < origin[0] + max_m)
        for b in self.boxes[near_x]:
            ta = (b[:3] - origin) * inv
            tb = (b[3:] - origin) * inv
            lo = np.minimum(ta, tb)
            hi = np.maximum(ta, tb)
            near = np.maximum(np.maximum(lo[:, 0], lo[:, 1]), lo[:, 2])
            far = np.minimum(np.minimum(hi[:, 0], hi[:, 1]), hi[:, 2])
            hit = (far >= near) & (near > 1e-6) & (near < t)
            t[hit], cls[hit] = near[hit], OBSTACLE
        return t, cls

    def blocked(self, xy: NDArray[np.float64], margin_m: float = 0.25) -> NDArray[np.bool_]:
        """Whether points (N, 2) lie inside a wall or a box (grown by `margin_m`)."""
        out = np.abs(xy[:, 1]) > self.half_width_m - margin_m
        for b in self.boxes:
            out |= (
                (xy[:, 0] > b[0] - margin_m)
                & (xy[:, 0] < b[3] + margin_m)
                & (xy[:, 1] > b[1] - margin_m)
                & (xy[:, 1] < b[4] + margin_m)
            )
        return out


_PALETTE = {
    FLOOR: (120, 120, 128),
    WALL: (205, 190, 160),
    OBSTACLE: (170, 60, 50),
    OTHER: (40, 40, 48),
}


def _shade(
    points: NDArray[np.float64], cls: NDArray[np.int64], t: NDArray[np.float64]
) -> NDArray[np.uint8]:
    """Class colour with a texture (tiles on the floor, stripes on walls) and distance fog."""
    rgb = np.zeros((cls.size, 3), np.float64)
    for c, col in _PALETTE.items():
        rgb[cls == c] = col
    tiles = ((np.floor(points[:, 0] * 2) + np.floor(points[:, 1] * 2)) % 2 == 0) & (cls == FLOOR)
    rgb[tiles] *= 0.8
    stripes = (np.floor(points[:, 0] * 1.5) % 2 == 0) & (cls == WALL)
    rgb[stripes] *= 0.9
    fog = np.clip(1.0 - np.nan_to_num(t, posinf=30.0) / 40.0, 0.4, 1.0)
    return np.clip(rgb * fog[:, None], 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class Walk:
    """The wearer's body poses. t_s (N,), position_m (N, 3), yaw_rad (N,) in the world."""

    t_s: NDArray[np.float64]
    position_m: NDArray[np.float64]
    yaw_rad: NDArray[np.float64]


def plan_walk(scene: CorridorScene, spec: SynthSpec, rng: np.random.Generator) -> Walk:
    """Weave down the corridor around the boxes at varying walking speed, with a gait bob."""
    dt = 1.0 / spec.pose_hz
    t = np.arange(0.0, spec.duration_s + 1e-9, dt)
    speed = spec.speed_mps * (1.0 + 0.12 * np.sin(2 * np.pi * t / rng.uniform(6, 10)))
    x = 1.0 + np.cumsum(speed) * dt
    # keep away from boxes: steer to the free side of each
    y_goal = np.zeros_like(x)
    for b in scene.boxes:
        side = -1.0 if b[1] > 0 else 1.0
        w = np.exp(-(((x - (b[0] + b[3]) / 2) / 1.5) ** 2))
        y_goal += side * 0.6 * w
    y_goal += 0.25 * np.sin(2 * np.pi * x / 9.0 + rng.uniform(0, 2 * np.pi))
    k = max(1, int(spec.pose_hz * 0.6))
    y = np.convolve(
        np.pad(y_goal, (k, k), mode="edge"), np.ones(2 * k + 1) / (2 * k + 1), mode="valid"
    )
    bob = 0.03 * np.sin(2 * np.pi * 1.9 * t)
    z = BODY_HEIGHT_M + bob
    yaw = np.arctan2(np.gradient(y, dt), np.gradient(x, dt))
    return Walk(t, np.stack([x, y, z], axis=1), yaw)


def t_body_camera() -> NDArray[np.float64]:
    """T_B_C (4, 4) of the chest camera: forward and up of the body origin, pitched down."""
    r_link = Rotation.from_euler("y", CAMERA_PITCH_DOWN_DEG, degrees=True)
    r_opt = Rotation.from_matrix(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))
    out = np.eye(4)
    out[:3, :3] = (r_link * r_opt).as_matrix()
    out[:3, 3] = (CAMERA_FORWARD_M, 0.0, CAMERA_HEIGHT_ABOVE_BODY_M)
    return out


def render(
    scene: CorridorScene,
    t_world_camera: NDArray[np.float64],
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    width: int,
    height: int,
) -> tuple[NDArray[np.uint8], NDArray[np.uint16], NDArray[np.uint8]]:
    """Colour (H, W, 3) uint8 RGB, depth (H, W) uint16 mm (0 beyond 20 m), classes (H, W)."""
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    d_cam = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
    r = t_world_camera[:3, :3]
    dirs = d_cam @ r.T
    origin = t_world_camera[:3, 3]
    t, cls = scene.cast(origin, dirs)
    pts = origin + dirs * np.nan_to_num(t, posinf=0.0)[:, None]
    rgb = _shade(pts, cls, t).reshape(height, width, 3)
    depth = np.where(np.isfinite(t) & (t < 20.0), np.round(t * 1000.0), 0).astype(np.uint16)
    return rgb, depth.reshape(height, width), cls.astype(np.uint8).reshape(height, width)


def _render_scaled(
    scene: CorridorScene,
    t_wc: NDArray[np.float64],
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    spec: SynthSpec,
) -> tuple[NDArray[np.uint8], NDArray[np.uint16], NDArray[np.uint8]]:
    n = spec.render_downscale
    if n == 1:
        return render(scene, t_wc, fx, fy, cx, cy, spec.width, spec.height)
    w, h = spec.width // n, spec.height // n
    rgb, depth, cls = render(scene, t_wc, fx / n, fy / n, cx / n, cy / n, w, h)
    size = (spec.width, spec.height)
    big_rgb = np.asarray(cv2.resize(rgb, size, interpolation=cv2.INTER_LINEAR), np.uint8)
    big_depth = np.asarray(cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST), np.uint16)
    big_cls = np.asarray(cv2.resize(cls, size, interpolation=cv2.INTER_NEAREST), np.uint8)
    return big_rgb, big_depth, big_cls


def write_corridor_recording(
    path: str | Path, spec: SynthSpec | None = None, fmt: str = "mcap"
) -> dict[str, Any]:
    """Write a synthetic recording and its ground-truth sidecar `<path>.json`; returns the truth."""
    spec = spec or SynthSpec()
    rng = np.random.default_rng(spec.seed)
    length = 4.0 + spec.duration_s * spec.speed_mps * 1.3 + 5.0
    scene = CorridorScene.random(length, rng)
    walk = plan_walk(scene, spec, rng)
    fx = fy = spec.width / (2 * math.tan(math.radians(87.0) / 2))  # D455 colour: 87 deg across
    cx, cy = spec.width / 2, spec.height / 2
    t_bc = t_body_camera()
    q_bc = Rotation.from_matrix(t_bc[:3, :3])
    r_link = Rotation.from_euler("y", CAMERA_PITCH_DOWN_DEG, degrees=True)
    start_ns = 1_700_000_000_000_000_000 + spec.seed * 1_000_000_000
    rot = Rotation.from_euler("z", walk.yaw_rad[:, None])
    quat = rot.as_quat()
    dt = 1.0 / spec.pose_hz
    vel = np.gradient(walk.position_m, dt, axis=0)
    yaw_rate = np.gradient(np.unwrap(walk.yaw_rad), dt)
    with RecordingWriter(path, fmt) as w:
        m = w.msgs
        w.add(
            "/tf_static",
            "tf2_msgs/msg/TFMessage",
            start_ns,
            m.tf(
                start_ns,
                [
                    (BODY_FRAME, CAMERA_LINK, t_bc[:3, 3], r_link.as_quat()),
                    (CAMERA_LINK, OPTICAL_FRAME, np.zeros(3), (r_link.inv() * q_bc).as_quat()),
                ],
            ),
        )
        frame_every = spec.pose_hz / spec.rgbd_hz
        next_frame = 0.0
        for i in range(walk.t_s.size):
            t_ns = start_ns + round(walk.t_s[i] * 1e9)
            w.add(
                ODOM_TOPIC,
                "nav_msgs/msg/Odometry",
                t_ns,
                m.odometry(
                    t_ns,
                    WORLD_FRAME,
                    BODY_FRAME,
                    walk.position_m[i],
                    quat[i],
                    vel[i],
                    np.array([0.0, 0.0, yaw_rate[i]]),
                ),
            )
            if i + 1e-9 < next_frame:
                continue
            next_frame += frame_every
            t_wb = np.eye(4)
            t_wb[:3, :3] = rot[i].as_matrix()
            t_wb[:3, 3] = walk.position_m[i]
            rgb, depth, cls = _render_scaled(scene, t_wb @ t_bc, fx, fy, cx, cy, spec)
            info = m.camera_info(t_ns, OPTICAL_FRAME, spec.width, spec.height, fx, fy, cx, cy)
            w.add(COLOR_INFO_TOPIC, "sensor_msgs/msg/CameraInfo", t_ns, info)
            w.add(DEPTH_INFO_TOPIC, "sensor_msgs/msg/CameraInfo", t_ns, info)
            w.add(
                COLOR_TOPIC,
                "sensor_msgs/msg/Image",
                t_ns,
                m.image(t_ns, OPTICAL_FRAME, rgb, "rgb8"),
            )
            w.add(
                DEPTH_TOPIC,
                "sensor_msgs/msg/Image",
                t_ns,
                m.image(t_ns, OPTICAL_FRAME, depth, "16UC1"),
            )
            if spec.semantic:
                w.add(
                    SEMANTIC_TOPIC,
                    "sensor_msgs/msg/Image",
                    t_ns,
                    m.image(t_ns, OPTICAL_FRAME, cls, "mono8"),
                )
    truth = {
        "spec": asdict(spec),
        "format": fmt,
        "start_ns": start_ns,
        "scene": {
            "kind": "corridor",
            "length_m": scene.length_m,
            "half_width_m": scene.half_width_m,
            "boxes": scene.boxes.tolist(),
        },
        "intrinsics": {"fx": fx, "fy": fy, "cx": cx, "cy": cy},
        "T_body_camera": t_bc.tolist(),
        "route": {
            "t_s": walk.t_s[:: max(1, int(spec.pose_hz / 20))].tolist(),
            "position_m": walk.position_m[:: max(1, int(spec.pose_hz / 20))].tolist(),
        },
    }
    side = Path(str(path) + ".json")
    side.write_text(json.dumps(truth))
    return truth
