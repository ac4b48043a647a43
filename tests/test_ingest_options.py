"""Ingest settings shown by what they change in the dataset, not only by their echo in the
marker: the time source, the camera extrinsic, the depth unit, the Canny cleanup settings,
the JPEG quality and the keyframe thresholds; and colour and depth from two cameras (other
frames, other intrinsics, other stamps), registered into the colour camera."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from egonav_cli.ingest import main as ingest_main
from scipy.spatial.transform import Rotation

from egonav_data import Dataset, IngestConfig, ingest, load_frames, load_keyframes
from egonav_data.recording.writers import RecordingWriter
from egonav_data.stages.depth import decode_depth_png
from egonav_data.store.layout import decode_color_jpeg

from .rigs import IDENT, OPT, T0

STEP = 50_000_000
COLOR, DEPTH = "/camera/color/image_raw", "/camera/depth/image_rect_raw"


def _matrix(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = Rotation.from_quat(q).as_matrix()
    t[:3, 3] = p
    return t


def _walk(
    path: Path,
    *,
    seconds: float = 3.0,
    rgb: Callable[[int], np.ndarray] | None = None,
    depth_mm: Callable[[int], np.ndarray] | None = None,
    tf_static: bool = True,
    yaw_rate: float = 0.0,
    speed: float = 1.0,
    pose_log_delay_s: float = 0.0,
    image_log_delay_s: float = 0.0,
    images_every: int = 10,
    image_offset_s: float = 0.0,
) -> Path:
    """Walking `speed` m/s along x (turning `yaw_rate` rad/s): odometry at 100 Hz, a camera
    `cam` looking ahead (on /tf_static unless `tf_static` is False), 32x24 colour and depth
    with camera_info with every `images_every`-th pose (10 Hz), `image_offset_s` after it.
    Header stamps are the true times; log times lag them by the delays (a recorder whose clock
    runs behind, a transport that delays images)."""
    rgb = rgb or (lambda i: np.full((24, 32, 3), 90, np.uint8))
    depth_mm = depth_mm or (lambda i: np.full((24, 32), 2000, np.uint16))
    with RecordingWriter(path, "mcap") as w:
        m = w.msgs
        if tf_static:
            tf = m.tf(T0, [("base_link", "cam", np.zeros(3), OPT)])
            w.add("/tf_static", "tf2_msgs/msg/TFMessage", T0, tf)
        for i in range(round(seconds * 100) + 1):
            t = T0 + i * 10_000_000
            q = Rotation.from_rotvec([0.0, 0.0, yaw_rate * i / 100]).as_quat()
            odom = m.odometry(t, "odom", "base_link", np.array([speed * i / 100, 0.0, 1.2]), q,
                              np.zeros(3), np.zeros(3))  # fmt: skip
            w.add("/odom", "nav_msgs/msg/Odometry", t + round(pose_log_delay_s * 1e9), odom)
            if i % images_every:
                continue
            t += round(image_offset_s * 1e9)
            log = t + round(image_log_delay_s * 1e9)
            c, d = rgb(i // images_every), depth_mm(i // images_every)
            h, wd = d.shape
            info = m.camera_info(t, "cam", wd, h, 30.0, 30.0, wd / 2, h / 2)
            w.add("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", log, info)
            w.add(COLOR, "sensor_msgs/msg/Image", log, m.image(t, "cam", c, "rgb8"))
            w.add(DEPTH, "sensor_msgs/msg/Image", log, m.image(t, "cam", d, "16UC1"))
    return path


def _done(src: Path, out: Path, cfg: IngestConfig | None = None):
    report = ingest([src], out, cfg)
    assert report.ok, report.summary()
    return report.recordings[0]


# --------------------------------------------------------------------------- time source
def test_time_source_log_against_header_stamps(tmp_path: Path) -> None:
    """Log times lag the header stamps: poses by 0.3 s, images by 0.34 s (0.04 s of transport
    on top). By header stamp (the default) the frames and the images keep their true times;
    with --time-source log every time is the log time: the frames 0.3 s later with the same
    poses, each keyframe at its image's log time, where the body had walked 4 cm further."""
    src = _walk(tmp_path / "clock.mcap", pose_log_delay_s=0.3, image_log_delay_s=0.34)
    _done(src, tmp_path / "hdr")
    f, k = load_frames(tmp_path / "hdr"), load_keyframes(tmp_path / "hdr")
    assert f["t_ns"][0] == T0 and len(f["t_ns"]) == 61
    np.testing.assert_allclose(f["position_m"][:, 0], (f["t_ns"] - T0) / 1e9, atol=1e-9)
    assert np.all((k["image_t_ns"] - T0) % 100_000_000 == 0)  # the images' header stamps
    np.testing.assert_allclose(
        k["T_world_camera"][:, 0, 3], (k["image_t_ns"] - T0) / 1e9, atol=1e-9
    )

    r = CliRunner().invoke(
        ingest_main, [str(src), "-o", str(tmp_path / "log"), "--time-source", "log", "-q"]
    )
    assert r.exit_code == 0, r.output
    g, kl = load_frames(tmp_path / "log"), load_keyframes(tmp_path / "log")
    np.testing.assert_array_equal(g["t_ns"], f["t_ns"] + 300_000_000)
    np.testing.assert_allclose(g["position_m"], f["position_m"], atol=1e-9)
    np.testing.assert_array_equal(kl["frame_index"], k["frame_index"])
    np.testing.assert_array_equal(kl["image_t_ns"], k["image_t_ns"] + 340_000_000)
    np.testing.assert_allclose(
        kl["T_world_camera"][:, 0, 3], k["T_world_camera"][:, 0, 3] + 0.04, atol=1e-9
    )
    marker = Dataset.open(tmp_path / "log").marker("clock")
    assert marker is not None and marker["config"]["time_source"] == "log"


# --------------------------------------------------------------------------- two cameras
BASELINE_M = 0.15
"""The depth camera sits this far along the colour camera's +x (to its right)."""
K_COLOR = (60.0, 60.0, 32.0, 24.0, 64, 48)
K_DEPTH = (28.0, 28.0, 16.0, 12.0, 32, 24)


def _two_cameras(path: Path) -> Path:
    """Colour (64x48, fx 60, frame cam_color) and depth (32x24, fx 28, frame cam_depth, 15 cm
    to the colour camera's right on /tf_static), each with its camera_info; depth stamped 8 ms
    after colour. The depth camera sees a wall 1 m away on its left half, 2 m on its right."""
    depth = np.full((24, 32), 2000, np.uint16)
    depth[:, :16] = 1000
    with RecordingWriter(path, "mcap") as w:
        m = w.msgs
        edges = [
            ("base_link", "cam_color", np.zeros(3), OPT),
            ("cam_color", "cam_depth", np.array([BASELINE_M, 0.0, 0.0]), IDENT),
        ]
        tf = m.tf(T0, edges)
        w.add("/tf_static", "tf2_msgs/msg/TFMessage", T0, tf)
        for i in range(301):
            t = T0 + i * 10_000_000
            odom = m.odometry(t, "odom", "base_link", np.array([i / 100, 0.0, 1.2]), IDENT,
                              np.zeros(3), np.zeros(3))  # fmt: skip
            w.add("/odom", "nav_msgs/msg/Odometry", t, odom)
            if i % 10:
                continue
            td = t + 8_000_000
            for topic, frame, (fx, fy, cx, cy, wd, h), stamp in (
                ("/camera/color/camera_info", "cam_color", K_COLOR, t),
                ("/camera/depth/camera_info", "cam_depth", K_DEPTH, td),
            ):
                info = m.camera_info(stamp, frame, wd, h, fx, fy, cx, cy)
                w.add(topic, "sensor_msgs/msg/CameraInfo", stamp, info)
            rgb = np.full((48, 64, 3), (200, 40, 90), np.uint8)
            w.add(COLOR, "sensor_msgs/msg/Image", t, m.image(t, "cam_color", rgb, "rgb8"))
            w.add(DEPTH, "sensor_msgs/msg/Image", td, m.image(td, "cam_depth", depth, "16UC1"))
    return path


def _wall_from_the_colour_camera() -> np.ndarray:
    """What the colour camera sees of the two walls, worked out per colour pixel: the nearest
    wall whose point on that pixel's ray falls on a depth pixel showing that wall."""
    fx, fy, cx, cy, w, h = K_COLOR
    dfx, dfy, dcx, dcy, _dw, dh = K_DEPTH
    vc, uc = np.mgrid[0:h, 0:w].astype(np.float64)
    out = np.zeros((h, w))
    for z, cols in ((2.0, (16, 32)), (1.0, (0, 16))):  # far first: the near wall overwrites
        x_d = (uc - cx) / fx * z - BASELINE_M  # the point in the depth camera
        y_d = (vc - cy) / fy * z
        ud = np.floor(x_d / z * dfx + dcx + 0.5)
        vd = np.floor(y_d / z * dfy + dcy + 0.5)
        seen = (ud >= cols[0]) & (ud < cols[1]) & (vd >= 0) & (vd < dh)
        out[seen] = z
    return out


def test_colour_and_depth_of_two_cameras_are_registered(tmp_path: Path) -> None:
    """Depth from its own camera (other frame, intrinsics and stamps) lands in the colour
    camera: the keyframe has the colour camera's intrinsics and size, its depth is the walls
    as the colour camera sees them (the near wall's edge 9 px right of where it would be with
    no extrinsic), its time the depth image's stamp and its pose the colour camera's then."""
    src = _two_cameras(tmp_path / "two.mcap")
    rec = _done(src, tmp_path / "ds", IngestConfig(canny_dilate_px=0))
    assert rec.unpaired_depth == 0 and rec.keyframes >= 2
    marker = Dataset.open(tmp_path / "ds").marker("two")
    assert marker is not None and marker["camera"]["depth_registered"] is True
    k = load_keyframes(tmp_path / "ds", images=True)
    fx, _fy, _cx, cy, w, h = K_COLOR
    assert np.all(k["fx"] == fx) and np.all(k["cy"] == cy)
    assert np.all(k["width"] == w) and np.all(k["height"] == h)
    want = _wall_from_the_colour_camera()
    for i in range(len(k["t_ns"])):
        depth = decode_depth_png(k["depth_png_mm"][i])
        assert depth.shape == (h, w)
        valid = depth > 0
        assert valid.mean() > 0.8
        assert (np.abs(depth - want)[valid] < 1e-3).mean() > 0.99
        # the row through the middle: near wall up to column 39, far wall after it
        row = depth[24]
        assert np.all(row[31:39][row[31:39] > 0] == 1.0) and np.all(row[42:] == 2.0)
        # the depth image's stamp, the colour camera's pose at it
        assert (int(k["image_t_ns"][i]) - T0) % 100_000_000 == 8_000_000
        x = (int(k["image_t_ns"][i]) - T0) / 1e9
        np.testing.assert_allclose(
            k["T_world_camera"][i], _matrix(np.array([x, 0.0, 1.2]), OPT), atol=1e-9
        )
        rgb = decode_color_jpeg(k["color_jpeg"][i]).astype(int)
        assert np.abs(rgb - (200, 40, 90)).max() <= 3


# --------------------------------------------------------------------------- extrinsic
def test_camera_extrinsic_from_the_config_places_the_camera(tmp_path: Path) -> None:
    """No /tf_static: the recording fails and names camera_extrinsic; with it set, every
    keyframe's camera is the body's pose times that extrinsic (here 0.2 m ahead, 0.5 m up,
    looking to the left)."""
    src = _walk(tmp_path / "notf.mcap", tf_static=False)
    r = ingest([src], tmp_path / "none").recordings[0]
    assert r.status == "failed" and "camera_extrinsic" in r.reason
    q = (Rotation.from_rotvec([0.0, 0.0, np.pi / 2]) * Rotation.from_quat(OPT)).as_quat()
    ext = (0.2, 0.0, 0.5, *q)
    _done(src, tmp_path / "ds", IngestConfig(camera_extrinsic=ext))
    k = load_keyframes(tmp_path / "ds")
    assert len(k["t_ns"]) >= 3
    t_bc = _matrix(np.array(ext[:3]), q)
    for i in range(len(k["t_ns"])):
        x = (int(k["image_t_ns"][i]) - T0) / 1e9  # the body at the image's time
        t_wb = _matrix(np.array([x, 0.0, 1.2]), IDENT)
        np.testing.assert_allclose(k["T_world_camera"][i], t_wb @ t_bc, atol=1e-9)
    # the camera looks along the world's +y: its optical axis, its position
    np.testing.assert_allclose(
        k["T_world_camera"][:, :3, 2], [[0.0, 1.0, 0.0]] * len(k["t_ns"]), atol=1e-9
    )
    np.testing.assert_allclose(k["T_world_camera"][:, 2, 3], 1.7, atol=1e-9)


# --------------------------------------------------------------------------- depth and images
def test_depth_unit_from_the_config_scales_the_depth(tmp_path: Path) -> None:
    """16-bit depth of 2000: 2 m by default (millimetres), 1 m at depth_unit_m 0.0005."""
    src = _walk(tmp_path / "units.mcap")
    _done(src, tmp_path / "mm")
    _done(src, tmp_path / "half", IngestConfig(depth_unit_m=0.0005))
    for name, metres in (("mm", 2.0), ("half", 1.0)):
        k = load_keyframes(tmp_path / name, images=True)
        for png in k["depth_png_mm"]:
            np.testing.assert_array_equal(decode_depth_png(png), np.float32(metres))
    marker = Dataset.open(tmp_path / "half").marker("units")
    assert marker is not None and marker["camera"]["depth_unit_m"] == 0.0005


def _step_depth(i: int) -> np.ndarray:
    """64x48 depth: a wall 1 m away on the left half, 2 m on the right."""
    d = np.full((48, 64), 2000, np.uint16)
    d[:, :32] = 1000
    return d


def _removed_columns(src: Path, out: Path, cfg: IngestConfig) -> int:
    """How many pixels of the middle row the cleanup invalidated (all keyframes alike)."""
    _done(src, out, cfg)
    k = load_keyframes(out, images=True)
    counts = {int((decode_depth_png(p)[24] == 0).sum()) for p in k["depth_png_mm"]}
    assert len(counts) == 1
    return counts.pop()


def test_canny_settings_and_depth_max_change_what_the_cleanup_removes(tmp_path: Path) -> None:
    """A 1 m step in depth: the default cleanup (Canny 25/32 on depth normalised to 10 m,
    edges dilated 10x10) removes a 10 px band; no dilation leaves the edge pixels alone;
    thresholds above the step's gradient, or normalising to 60 m (the step is then 4 grey
    levels), remove nothing."""
    src = _walk(
        tmp_path / "step.mcap",
        rgb=lambda i: np.full((48, 64, 3), 90, np.uint8),
        depth_mm=_step_depth,
    )
    default = _removed_columns(src, tmp_path / "default", IngestConfig())
    assert 10 <= default <= 12
    assert 1 <= _removed_columns(src, tmp_path / "d0", IngestConfig(canny_dilate_px=0)) <= 2
    d4 = _removed_columns(src, tmp_path / "d4", IngestConfig(canny_dilate_px=4))
    assert 4 <= d4 <= 6 and d4 < default
    high = IngestConfig(canny_low=150, canny_high=200)
    assert _removed_columns(src, tmp_path / "high", high) == 0
    assert _removed_columns(src, tmp_path / "far", IngestConfig(depth_max_m=60.0)) == 0


def test_jpeg_quality_sets_the_colour_images_fidelity(tmp_path: Path) -> None:
    """Quality 20 against the default 95: half the bytes, four times the error."""

    def texture(i: int) -> np.ndarray:
        v, u = np.mgrid[0:48, 0:64]
        wave = 60 * np.sin(u / 2.0 + i) * np.cos(v / 3.0)
        rgb = np.stack([128 + wave, 100 + 2 * u, 200 - 2.5 * v], -1)
        return np.clip(rgb, 0, 255).astype(np.uint8)

    flat = np.full((48, 64), 2000, np.uint16)
    src = _walk(tmp_path / "texture.mcap", rgb=texture, depth_mm=lambda i: flat)
    out = {}
    for q in (95, 20):
        _done(src, tmp_path / f"q{q}", IngestConfig(jpeg_quality=q))
        k = load_keyframes(tmp_path / f"q{q}", images=True)
        n = ((k["image_t_ns"] - T0) // 100_000_000).astype(int)
        err = [
            np.abs(decode_color_jpeg(j).astype(int) - texture(int(i)).astype(int)).mean()
            for j, i in zip(k["color_jpeg"], n, strict=True)
        ]
        out[q] = (sum(len(j) for j in k["color_jpeg"]), float(np.mean(err)))
    assert out[20][0] < 0.65 * out[95][0], out  # smaller files ...
    assert out[20][1] > 2.5 * out[95][1], out  # ... further from the image


# --------------------------------------------------------------------------- keyframes
def _expected_keyframes(
    f: dict, t_bc: np.ndarray, angle_deg: float, distance_m: float
) -> list[int]:
    """The keyframe rule worked out on the frames: the first, then each frame whose camera
    turned more than `angle_deg` or moved more than `distance_m` since the last one (every
    frame here has images)."""
    cams = [
        _matrix(p, q) @ t_bc for p, q in zip(f["position_m"], f["orientation_xyzw"], strict=True)
    ]
    out = [0]
    for i in range(1, len(cams)):
        a, b = cams[out[-1]], cams[i]
        turn = np.degrees(Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).magnitude())
        if turn > angle_deg or np.linalg.norm(b[:3, 3] - a[:3, 3]) > distance_m:
            out.append(i)
    return out


@pytest.mark.parametrize(
    ("what", "cfg", "first"),
    [
        ("distance", IngestConfig(), [0, 19, 38]),
        ("distance", IngestConfig(keyframe_distance_m=0.5), [0, 10, 20, 30]),
        ("angle", IngestConfig(), [0, 10, 20]),
        ("angle", IngestConfig(keyframe_angle_deg=40.0), [0, 25, 50]),
    ],
)
def test_keyframe_thresholds_set_where_keyframes_fall(
    what: str, cfg: IngestConfig, first: list[int], tmp_path: Path
) -> None:
    """Images at 20 Hz (on every frame). Walking 1.1 m/s: a keyframe each time the camera
    has moved more than keyframe_distance_m; turning on the spot at 33 deg/s: each time it has
    turned more than keyframe_angle_deg."""
    speed, yaw_rate = (0.0, np.radians(33.0)) if what == "angle" else (1.1, 0.0)
    src = _walk(tmp_path / f"{what}.mcap", seconds=4.0, speed=speed, yaw_rate=yaw_rate,
                images_every=5)  # fmt: skip
    _done(src, tmp_path / "ds", cfg)
    f, k = load_frames(tmp_path / "ds"), load_keyframes(tmp_path / "ds")
    got = k["frame_index"].tolist()
    assert got[: len(first)] == first
    t_bc = _matrix(np.zeros(3), OPT)
    assert got == _expected_keyframes(f, t_bc, cfg.keyframe_angle_deg, cfg.keyframe_distance_m)


@pytest.mark.parametrize(
    ("tolerance_s", "want"), [(None, [0, 21, 50]), (0.025, [1, 31])], ids=["default", "0.025"]
)
def test_image_tolerance_decides_which_frame_takes_the_images(
    tolerance_s: float | None, want: list[int], tmp_path: Path
) -> None:
    """Images at 2 Hz, 30 ms after the grid's frames; walking 1 m/s. A keyframe candidate
    without an image within image_tolerance_s of its time passes the candidacy on: at the
    default 0.05 s frame 0 takes the image 30 ms after it; at 0.025 s only frame 1 (20 ms
    before that image) may, and the next keyframe waits for a frame 20 ms after an image."""
    src = _walk(tmp_path / "late.mcap", images_every=50, image_offset_s=0.03)
    cfg = IngestConfig() if tolerance_s is None else IngestConfig(image_tolerance_s=tolerance_s)
    _done(src, tmp_path / "ds", cfg)
    f, k = load_frames(tmp_path / "ds"), load_keyframes(tmp_path / "ds")
    assert k["frame_index"].tolist() == want
    gap = np.abs(k["image_t_ns"] - f["t_ns"][k["frame_index"]])
    assert np.all(gap <= round(cfg.image_tolerance_s * 1e9))


# --------------------------------------------------------------------------- grid, reorder
def test_fps_sets_the_grid(tmp_path: Path) -> None:
    src = _walk(tmp_path / "walk.mcap")
    rec = _done(src, tmp_path / "ds", IngestConfig(fps=10.0))
    f = load_frames(tmp_path / "ds")
    assert rec.frames == len(f["t_ns"]) == 31  # 3 s at 10 Hz, both ends
    assert np.all(np.diff(f["t_ns"]) == 100_000_000)
    np.testing.assert_allclose(f["position_m"][:, 0], (f["t_ns"] - T0) / 1e9, atol=1e-9)


def _late_poses(path: Path) -> Path:
    """Odometry at 100 Hz for 4 s (1 m/s along x), header stamps the true times; the 10
    messages of 2.20-2.29 s held by the transport and logged together at 2.60 s, 0.31-0.40 s
    behind the newest stamp by then."""
    with RecordingWriter(path, "mcap") as w:
        m = w.msgs
        for i in range(401):
            t = T0 + i * 10_000_000
            odom = m.odometry(t, "odom", "base_link", np.array([i / 100, 0.0, 1.2]), IDENT,
                              np.zeros(3), np.zeros(3))  # fmt: skip
            log = T0 + 2_600_000_000 + i if 220 <= i < 230 else t
            w.add("/odom", "nav_msgs/msg/Odometry", log, odom)
    return path


def test_reorder_window_puts_late_poses_back_or_counts_them(tmp_path: Path) -> None:
    """Within the default 0.5 s window the late poses go back in their place (no drop, the
    frames on the line); with a 0.3 s window all ten (0.31-0.40 s behind) are dropped and
    counted, with 0.35 s the five more than 0.35 s behind."""
    src = _late_poses(tmp_path / "late.mcap")
    kept = _done(src, tmp_path / "kept", IngestConfig(pose_only=True))
    assert kept.dropped.out_of_order == 0 and kept.dropped.total() == 0
    f = load_frames(tmp_path / "kept")
    np.testing.assert_allclose(f["position_m"][:, 0], (f["t_ns"] - T0) / 1e9, atol=1e-9)
    dropped = _done(src, tmp_path / "dropped", IngestConfig(pose_only=True, reorder_window_s=0.3))
    assert dropped.dropped.out_of_order == 10
    tight = _done(src, tmp_path / "tight", IngestConfig(pose_only=True, reorder_window_s=0.35))
    assert tight.dropped.out_of_order == 5  # 0.36-0.40 s behind: 2.20-2.24 s


def test_late_poses_among_on_time_ones_cost_only_themselves(tmp_path: Path) -> None:
    """The 30 messages of 2.0-2.3 s logged 0.35 s late, each among the on-time ones, with a
    0.2 s window: those 30 are dropped, no more. The late ones pull the ten neighbours'
    median back, so the on-time ones look ahead of it; their own log times say they are
    not (before that second test, 14 on-time poses went with them)."""
    path = tmp_path / "interleaved.mcap"
    with RecordingWriter(path, "mcap") as w:
        m = w.msgs
        for i in range(401):
            t = T0 + i * 10_000_000
            odom = m.odometry(t, "odom", "base_link", np.array([i / 100, 0.0, 1.2]), IDENT,
                              np.zeros(3), np.zeros(3))  # fmt: skip
            late = 350_000_000 if 200 <= i < 230 else 0
            w.add("/odom", "nav_msgs/msg/Odometry", t + late, odom)
    rec = _done(path, tmp_path / "ds", IngestConfig(pose_only=True, reorder_window_s=0.2))
    assert rec.dropped.out_of_order == 30 and rec.dropped.total() == 30
    f = load_frames(tmp_path / "ds")
    np.testing.assert_allclose(f["position_m"][:, 0], (f["t_ns"] - T0) / 1e9, atol=1e-9)


def test_a_header_from_the_future_is_dropped_where_log_times_say_so(tmp_path: Path) -> None:
    """One odometry header an hour ahead of the others and of its own log time: dropped and
    counted, the rest kept."""
    path = tmp_path / "future.mcap"
    with RecordingWriter(path, "mcap") as w:
        m = w.msgs
        for i in range(301):
            t = T0 + i * 10_000_000
            stamp = t + (3600 * 10**9 if i == 150 else 0)
            odom = m.odometry(stamp, "odom", "base_link", np.array([i / 100, 0.0, 1.2]), IDENT,
                              np.zeros(3), np.zeros(3))  # fmt: skip
            w.add("/odom", "nav_msgs/msg/Odometry", t, odom)
    rec = _done(path, tmp_path / "ds", IngestConfig(pose_only=True))
    assert rec.dropped.out_of_order == 1 and rec.frames == 61


def test_one_path_as_a_string_is_one_recording(
    tiny_mcap: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`ingest("walk.mcap", out)`: the one recording, not its name's characters (one of which,
    ".", would search the working folder, here holding another recording)."""
    import shutil

    cwd = tmp_path / "cwd"
    cwd.mkdir()
    shutil.copy(tiny_mcap, cwd / "other.mcap")
    shutil.copy(tiny_mcap, cwd / "walk.mcap")
    monkeypatch.chdir(cwd)
    for i, given in enumerate(("./walk.mcap", Path("./walk.mcap"))):
        report = ingest(given, tmp_path / f"ds{i}")
        assert [r.recording_id for r in report.recordings] == ["walk"], report.summary()
        assert report.ok
    # a config may be a mapping of its settings, as a TOML's [ingest] holds them
    report = ingest("walk.mcap", tmp_path / "dict", {"keyframe_distance_m": 0.5})
    marker = Dataset.open(tmp_path / "dict").markers()["walk"]
    assert report.ok and marker["config"]["keyframe_distance_m"] == 0.5
    from egonav_data import ConfigError

    with pytest.raises(ConfigError, match="unknown"):
        ingest("walk.mcap", tmp_path / "bad", {"keyframe_distanse_m": 0.5})
    with pytest.raises(ConfigError, match="an IngestConfig or a mapping of its settings, got int"):
        ingest("walk.mcap", tmp_path / "bad", 3)  # type: ignore[arg-type]
    assert not (tmp_path / "bad").exists()
