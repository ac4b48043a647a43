"""A synthetic recording: world, walk and sensors written as a real container, with the
ground truth beside it (`<path>.json`). Same config and seed, same bytes."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from .._version import __version__
from ..atomic import write_json_atomic
from ..config import SPLITS
from ..errors import ConfigError
from ..recording.writers import FORMATS, RecordingWriter
from .sensors import Camera, DepthNoise, Renderer, SensorNoise
from .walker import Walk, plan_walk
from .world import World, build_mesh, plan_world

ODOM_TOPIC = "/t265/odom/sample"
COLOR_TOPIC = "/camera/camera/color/image_raw"
COLOR_INFO_TOPIC = "/camera/camera/color/camera_info"
DEPTH_TOPIC = "/camera/camera/aligned_depth_to_color/image_raw"
DEPTH_INFO_TOPIC = "/camera/camera/aligned_depth_to_color/camera_info"
SEMANTIC_TOPIC = "/camera/camera/semantic/image_raw"
JOINTS_TOPIC = "/joint_states"
WORLD_FRAME, BODY_FRAME, CAMERA_LINK, OPTICAL_FRAME = (
    "odom",
    "base_link",
    "camera_link",
    "camera_color_optical_frame",
)
JOINT_NAMES = ("hip_left", "knee_left", "hip_right", "knee_right")
CAMERA_FORWARD_M, CAMERA_UP_M, CAMERA_PITCH_DOWN_DEG = 0.10, 0.15, 12.0
START_NS = 1_700_000_000_000_000_000


@dataclass(frozen=True)
class SynthConfig:
    """What to make. Rates in Hz, sizes in pixels, times in s; validated on construction."""

    duration_s: float = 30.0
    width: int = 848
    height: int = 480
    rgbd_hz: float = 15.0
    pose_hz: float = 200.0
    seed: int = 0
    split: str = "train"
    outdoor_share: float = 0.4
    depth_noise: bool = True
    drift_m_per_sqrt_s: float = 0.0
    """Odometry drift: a random walk of this many metres per square-root second (0: none)."""
    joints: bool = False
    semantic: bool = True
    render_downscale: int = 1
    """Ray-cast at 1/n of the resolution and upscale (quick previews, benchmarks)."""
    threads: int = 0
    """Threads for ray casting; 0: all cores."""

    def __post_init__(self) -> None:
        if not (0 < self.duration_s <= 3600):
            raise ConfigError(f"duration must be in (0, 3600] s, got {self.duration_s}")
        if not (16 <= self.width <= 4096 and 16 <= self.height <= 4096):
            raise ConfigError(f"resolution must be 16..4096 a side, got {self.width}x{self.height}")
        if not (15 <= self.rgbd_hz <= 30 or self.rgbd_hz in (5, 6, 10)):
            raise ConfigError(f"rgbd_hz must be 15..30 (or 5, 6, 10 for tests), got {self.rgbd_hz}")
        if not (20 <= self.pose_hz <= 1000):
            raise ConfigError(f"pose_hz must be in 20..1000, got {self.pose_hz}")
        if self.split not in SPLITS:
            raise ConfigError(f"split must be one of {', '.join(SPLITS)}, got {self.split!r}")
        if self.seed < 0:
            raise ConfigError(f"seed must be 0 or more, got {self.seed}")
        if not (0.0 <= self.outdoor_share <= 1.0):
            raise ConfigError(f"outdoor_share must be in 0..1, got {self.outdoor_share}")
        if not (1 <= self.render_downscale <= 8):
            raise ConfigError(f"render_downscale must be in 1..8, got {self.render_downscale}")
        if self.drift_m_per_sqrt_s < 0:
            raise ConfigError(f"drift must be 0 or more, got {self.drift_m_per_sqrt_s}")

    @property
    def world_seed(self) -> int:
        """Scenes of the three splits come from disjoint seeds: train 3k, val 3k+1, test 3k+2."""
        return 3 * self.seed + SPLITS.index(self.split)


def t_body_camera() -> NDArray[np.float64]:
    """T_B_C (4, 4): the chest camera, forward and up of the torso origin, pitched down."""
    r = Rotation.from_euler("y", CAMERA_PITCH_DOWN_DEG, degrees=True) * _optical()
    out = np.eye(4)
    out[:3, :3] = r.as_matrix()
    out[:3, 3] = (CAMERA_FORWARD_M, 0.0, CAMERA_UP_M)
    return out


def _optical() -> Rotation:
    return Rotation.from_matrix(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))


def body_rotations(walk: Walk) -> Rotation:
    return Rotation.from_euler("ZX", np.stack([walk.yaw_rad, walk.roll_rad], axis=1))


def make_world(cfg: SynthConfig) -> tuple[World, Walk]:
    """The world and the walk a config makes (deterministic)."""
    world = plan_world(cfg.world_seed, cfg.duration_s * 1.6 * 1.1 + 15.0, cfg.outdoor_share)
    rng = np.random.default_rng([cfg.world_seed, 1])
    walk = plan_walk(world, cfg.duration_s, cfg.pose_hz, rng)
    return world, walk


def write_synthetic_recording(
    path: str | Path, cfg: SynthConfig | None = None, fmt: str = "mcap", preview: int = 0
) -> dict[str, Any]:
    """Write the recording and its sidecar `<path>.json`; returns the sidecar's content.

    With `preview` > 0, also `<path>.top.png` (the scene from above with the walk) and
    `<path>.frames.png` (that many camera frames: colour, depth, classes)."""
    cfg = cfg or SynthConfig()
    if fmt not in FORMATS:
        raise ConfigError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    world, walk = make_world(cfg)
    build_mesh(world)
    n = cfg.render_downscale
    cam = Camera.d455(cfg.width, cfg.height)
    render_cam = Camera.d455(cfg.width // n, cfg.height // n) if n > 1 else cam
    renderer = Renderer(world, render_cam, cfg.threads)
    noise = SensorNoise(
        np.random.default_rng([cfg.world_seed, 2]), cam, DepthNoise(enabled=cfg.depth_noise)
    )
    rng_drift = np.random.default_rng([cfg.world_seed, 3])
    t_bc = t_body_camera()
    rot = body_rotations(walk)
    dt = 1.0 / cfg.pose_hz
    vel_world = np.gradient(walk.position_m, dt, axis=0)
    yaw_rate = np.gradient(np.unwrap(walk.yaw_rad), dt)
    odom_pos, odom_yaw = _drift(walk, cfg, rng_drift)
    odom_rot = Rotation.from_euler("ZX", np.stack([odom_yaw, walk.roll_rad], axis=1))
    odom_quat = odom_rot.as_quat()
    start_ns = START_NS + cfg.world_seed * 1_000_000_000
    frame_times = np.arange(0.0, cfg.duration_s + 1e-9, 1.0 / cfg.rgbd_hz)
    frame_idx = np.searchsorted(walk.t_s, frame_times - 1e-9)
    frame_at = {int(i) for i in frame_idx if i < walk.t_s.size}
    r_link = Rotation.from_euler("y", CAMERA_PITCH_DOWN_DEG, degrees=True)
    shown = sorted(frame_at)
    keep = {shown[round(k)] for k in np.linspace(0, len(shown) - 1, preview)} if preview else set()
    sheet: list[tuple[float, NDArray[np.uint8], NDArray[np.float32], NDArray[np.uint8]]] = []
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
                    (CAMERA_LINK, OPTICAL_FRAME, np.zeros(3), _optical().as_quat()),
                ],
            ),
        )
        for i in range(walk.t_s.size):
            t_ns = start_ns + round(walk.t_s[i] * 1e9)
            v_body = odom_rot[i].inv().apply(vel_world[i])
            w.add(
                ODOM_TOPIC,
                "nav_msgs/msg/Odometry",
                t_ns,
                m.odometry(
                    t_ns,
                    WORLD_FRAME,
                    BODY_FRAME,
                    odom_pos[i],
                    odom_quat[i],
                    v_body,
                    np.array([0.0, 0.0, yaw_rate[i]]),
                ),
            )
            if cfg.joints:
                w.add(
                    JOINTS_TOPIC,
                    "sensor_msgs/msg/JointState",
                    t_ns,
                    m.joint_state(t_ns, list(JOINT_NAMES), _joint_angles(walk, i)),
                )
            if i not in frame_at:
                continue
            t_wb = np.eye(4)
            t_wb[:3, :3] = rot[i].as_matrix()
            t_wb[:3, 3] = walk.position_m[i]
            frame = renderer.render(t_wb @ t_bc, float(walk.t_s[i]))
            rgb, depth, labels = _upscale(frame.rgb, frame.depth_m, frame.labels, cam)
            depth = noise.depth(depth)
            rgb = noise.color(rgb)
            if i in keep:
                sheet.append((float(walk.t_s[i]), rgb, depth, labels))
            depth_mm = np.round(np.clip(depth, 0, 65.535) * 1000.0).astype(np.uint16)
            info = m.camera_info(
                t_ns, OPTICAL_FRAME, cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy
            )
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
                m.image(t_ns, OPTICAL_FRAME, depth_mm, "16UC1"),
            )
            if cfg.semantic:
                w.add(
                    SEMANTIC_TOPIC,
                    "sensor_msgs/msg/Image",
                    t_ns,
                    m.image(t_ns, OPTICAL_FRAME, labels, "mono8"),
                )
    truth = _truth(cfg, fmt, world, walk, cam, t_bc, start_ns)
    write_json_atomic(Path(str(path) + ".json"), truth)
    if preview:
        from .preview import frames_sheet, top_view

        top_view(world, walk, Path(str(path) + ".top.png"))
        frames_sheet(sheet, Path(str(path) + ".frames.png"))
    return truth


def _upscale(
    rgb: NDArray[np.uint8], depth: NDArray[np.float32], labels: NDArray[np.uint8], cam: Camera
) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.uint8]]:
    if rgb.shape[1] == cam.width and rgb.shape[0] == cam.height:
        return rgb, depth, labels
    import cv2

    size = (cam.width, cam.height)
    return (
        np.asarray(cv2.resize(rgb, size, interpolation=cv2.INTER_LINEAR), np.uint8),
        np.asarray(cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST), np.float32),
        np.asarray(cv2.resize(labels, size, interpolation=cv2.INTER_NEAREST), np.uint8),
    )


def _drift(
    walk: Walk, cfg: SynthConfig, rng: np.random.Generator
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Odometry as a tracker reports it: the truth plus a random walk in x, y and yaw."""
    if cfg.drift_m_per_sqrt_s == 0:
        return walk.position_m, walk.yaw_rad
    dt = 1.0 / cfg.pose_hz
    steps = rng.standard_normal((walk.t_s.size, 3)) * math.sqrt(dt)
    steps[0] = 0
    walk_xy = np.cumsum(steps[:, :2], axis=0) * cfg.drift_m_per_sqrt_s
    yaw = np.cumsum(steps[:, 2]) * cfg.drift_m_per_sqrt_s * 0.05  # rad per sqrt s per m
    pos = walk.position_m.copy()
    pos[:, :2] += walk_xy
    return pos, walk.yaw_rad + yaw


def _joint_angles(walk: Walk, i: int) -> NDArray[np.float64]:
    """Hips and knees (rad) of a walking gait at the walk's phase, fading when standing."""
    ph, amp = walk.gait_phase_rad[i] / 2, min(walk.speed_mps[i] / 1.3, 1.2)
    hip = 0.35 * amp * math.sin(ph)
    knee = lambda a: 0.1 + 0.55 * amp * max(0.0, math.sin(a + 0.6))  # noqa: E731
    return np.array([hip, knee(ph), -hip, knee(ph + math.pi)])


def _truth(
    cfg: SynthConfig,
    fmt: str,
    world: World,
    walk: Walk,
    cam: Camera,
    t_bc: NDArray[np.float64],
    start_ns: int,
) -> dict[str, Any]:
    every = max(1, round(cfg.pose_hz / 20.0))
    return {
        "tool": "egonav-synth",
        "tool_version": __version__,
        "config": asdict(cfg),
        "format": fmt,
        "seed": cfg.seed,
        "split": cfg.split,
        "world_seed": cfg.world_seed,
        "start_ns": start_ns,
        "scene": world.layout(),
        "branch_choices": [
            {
                "position": list(f.position),
                "kind": f.kind,
                "headings_rad": list(f.headings_rad),
                "probabilities": list(f.probabilities),
                "chosen": f.chosen,
            }
            for f in world.forks
        ],
        "pauses": [{"start_s": a, "duration_s": b} for a, b in walk.pauses],
        "intrinsics": {
            "fx": cam.fx,
            "fy": cam.fy,
            "cx": cam.cx,
            "cy": cam.cy,
            "width": cam.width,
            "height": cam.height,
        },
        "T_body_camera": t_bc.tolist(),
        "route": {
            "t_s": walk.t_s[::every].tolist(),
            "position_m": walk.position_m[::every].round(6).tolist(),
            "yaw_rad": walk.yaw_rad[::every].round(6).tolist(),
        },
        "topics": {
            "pose": ODOM_TOPIC,
            "color": COLOR_TOPIC,
            "depth": DEPTH_TOPIC,
            "semantic": SEMANTIC_TOPIC if cfg.semantic else None,
            "joints": JOINTS_TOPIC if cfg.joints else None,
        },
    }
