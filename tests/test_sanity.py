"""Axes and plausibility: the up axis the poses suggest against the configured one, TUM camera
poses turned into the body's, and warnings where a recording is implausible for a walk."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from egonav_data import Dataset, IngestConfig, ingest, load_frames, load_keyframes
from egonav_data.errors import ConfigError
from egonav_data.recording.folders import TumTrajectoryRecording
from egonav_data.stages.sanity import (
    check_walk,
    check_world_up,
    estimate_up,
    floor_normal,
    up_from_floors,
)
from egonav_data.synth import SynthConfig, write_synthetic_recording
from egonav_data.types import CameraIntrinsics

from .conftest import real, snapshot
from .rigs import T0, add_odom, camera_rig

HZ = 20
Z_TO_MINUS_Y = Rotation.from_euler("x", 90, degrees=True)
"""Maps a Z-up world's vectors into a Y-down one (+z -> -y): a 7-Scenes-like source."""


def loop_walk(seconds: float = 20.0, speed_mps: float = 1.3, hz: float = HZ):
    """A walk around a 4 m circle with a 2 cm gait bob, heading along the path, Z up:
    (t_ns (N,), position_m (N, 3), orientation_xyzw (N, 4))."""
    t = np.arange(0.0, seconds, 1.0 / hz)
    a = speed_mps * t / 4.0
    pos = np.stack([4 * np.cos(a), 4 * np.sin(a), 1.3 + 0.02 * np.sin(2 * np.pi * 1.8 * t)], 1)
    quat = Rotation.from_euler("z", (a + np.pi / 2)[:, None]).as_quat()
    return T0 + np.round(t * 1e9).astype(np.int64), pos, quat


def _in_source(rot: Rotation, pos: np.ndarray, quat: np.ndarray):
    return rot.apply(pos), (rot * Rotation.from_quat(quat)).as_quat()


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(
        np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))
    )


# --------------------------------------------------------------------------- world up
def test_up_is_the_normal_of_the_plane_a_walk_keeps_to() -> None:
    _, pos, quat = loop_walk()
    est = estimate_up(*_in_source(Z_TO_MINUS_Y, pos, quat))
    assert est is not None and est.signed and "plane" in est.how
    assert _angle_deg(est.up, np.array([0.0, -1.0, 0.0])) < 1.0
    told = check_world_up("+z", est)
    assert told is not None
    assert told.startswith("world_up +z is 90 degrees from the up the poses suggest, -y")
    assert "Pass --world-up -y" in told
    assert check_world_up("-y", est) is None
    # the same walk in a Z-up world: nothing to say
    assert check_world_up("+z", estimate_up(pos, quat)) is None


def test_up_along_the_plane_normal_with_the_side_unknown() -> None:
    """Optical camera poses (z forward) over a plane: the body's z axes say nothing about
    which side is up, so both signs are offered."""
    _, pos, quat = loop_walk()
    optical = (Rotation.from_quat(quat) * Rotation.from_euler("y", 90, degrees=True)).as_quat()
    est = estimate_up(*_in_source(Z_TO_MINUS_Y, pos, optical))
    assert est is not None and not est.signed
    told = check_world_up("+z", est)
    assert told is not None and "--world-up +y or -y" in told and "do not tell" in told
    assert check_world_up("+y", est) is None and check_world_up("-y", est) is None


def test_a_short_handheld_trajectory_takes_up_from_the_body() -> None:
    """Under 2 m of ground the plane says nothing; the body's mean z axis (10 degrees off
    -y here) does."""
    t = np.linspace(0, 10, 200)
    pos = np.stack([0.3 * np.sin(t), 0.1 * np.cos(t), 0.2 * np.sin(0.5 * t)], 1)
    sway = Rotation.from_euler("z", 0.3 * np.sin(t)[:, None])
    tilt = sway * Rotation.from_euler("x", 10, degrees=True)
    src_pos, src_quat = _in_source(Z_TO_MINUS_Y, pos, tilt.as_quat())
    est = estimate_up(src_pos, src_quat)
    assert est is not None and "body" in est.how
    mean_z = Rotation.from_quat(src_quat).as_matrix()[:, :, 2].mean(0)
    assert _angle_deg(est.up, mean_z) < 1e-6
    assert 9.0 < _angle_deg(est.up, np.array([0.0, -1.0, 0.0])) < 11.0
    told = check_world_up("+z", est)
    assert told is not None and "Pass --world-up -y" in told


@pytest.mark.parametrize(("pitch_deg", "warns"), [(20, False), (43, False), (70, True)])
def test_a_pitched_camera_warns_only_when_another_axis_fits(pitch_deg: int, warns: bool) -> None:
    """A camera looking down at a desk tilts the body's z axis: within 30 degrees of +z it
    agrees; at 43 degrees +z still fits best (no other value would help); at 70 degrees
    another axis fits better."""
    t = np.linspace(0, 10, 200)
    pos = np.stack([0.2 * np.sin(t), 0.2 * np.cos(t), np.zeros_like(t)], 1)
    quat = Rotation.from_euler("y", np.full((t.size, 1), pitch_deg), degrees=True).as_quat()
    told = check_world_up("+z", estimate_up(pos, quat))
    assert (told is not None) == warns, told


def test_no_estimate_from_poses_that_say_nothing() -> None:
    rng = np.random.default_rng(0)
    pos = rng.normal(0, 0.1, (300, 3))
    assert estimate_up(pos, Rotation.random(300, random_state=1).as_quat()) is None
    assert check_world_up("+z", None) is None


def test_sevenscenes_without_world_up_is_told_y_down(tmp_path: Path) -> None:
    src = real("sevenscenes_redkitchen")
    plain = ingest([src], tmp_path / "plain", IngestConfig(pose_only=True)).recordings[0]
    assert plain.status == "done", plain.reason
    (told,) = [w for w in plain.warnings if w.startswith("world_up")]
    assert "world_up +z is 9" in told and "Pass --world-up -y" in told
    fixed = ingest([src], tmp_path / "fixed", IngestConfig(pose_only=True, world_up="-y"))
    assert not [w for w in fixed.recordings[0].warnings if "world_up" in w]


# --------------------------------------------------------------------------- up from depth
CAM = CameraIntrinsics(100.0, 100.0, 80.0, 60.0, 160, 120)
BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""R_body_optical: the optical z is the body's forward x, the optical y its down."""


def _room_view(pitch_down_deg: float, roll_deg: float, planes, height_m: float = 1.5):
    """(depth (120, 160) m, T_world_camera) of a camera at `height_m` looking along +x with
    its pitch and roll, into planes given as (unit normal, offset): n . p = offset. The
    nearest plane in front of each pixel, with Kinect-like noise (sigma 0.003 d^2)."""
    r_wb = Rotation.from_euler("xy", [roll_deg, pitch_down_deg], degrees=True).as_matrix()
    t_wc = np.eye(4)
    t_wc[:3, :3] = r_wb @ BODY_OPTICAL
    t_wc[:3, 3] = [0.0, 0.0, height_m]
    u, v = np.meshgrid(np.arange(CAM.width), np.arange(CAM.height))
    rays = np.stack([(u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, np.ones(u.shape)], -1)
    world_rays = rays @ t_wc[:3, :3].T
    best = np.full(u.shape, np.inf)
    for n, off in planes:
        n = np.asarray(n, float)
        denom = world_rays @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (off - n @ t_wc[:3, 3]) / denom
        best = np.where((t > 0) & (t < best), t, best)  # t is the optical z: rays have z 1
    depth = np.where(np.isfinite(best) & (best < 8.0), best, 0.0)
    rng = np.random.default_rng(3)
    depth = np.where(depth > 0, depth + rng.normal(0, 1, depth.shape) * 0.003 * depth**2, 0.0)
    return depth.astype(np.float32), t_wc


FLOOR = ((0.0, 0.0, 1.0), 0.0)
WALL_AHEAD = ((1.0, 0.0, 0.0), 4.0)
WALL_LEFT = ((0.0, 1.0, 0.0), 1.2)
CEILING = ((0.0, 0.0, 1.0), 2.6)


def test_the_floor_in_a_depth_image_gives_up_in_the_world() -> None:
    """A camera pitched 15 degrees down and rolled 8 degrees sees a floor, a wall ahead and
    one to its left: up comes out +z within a degree. The camera's own up (optical -y taken
    to the world) is 17 degrees off: the pose alone would not do."""
    depth, t_wc = _room_view(15.0, 8.0, [FLOOR, WALL_AHEAD, WALL_LEFT])
    up = floor_normal(depth, CAM, t_wc)
    assert up is not None
    assert _angle_deg(up, np.array([0.0, 0.0, 1.0])) < 1.0
    assert _angle_deg(t_wc[:3, :3] @ [0.0, -1.0, 0.0], np.array([0.0, 0.0, 1.0])) > 16.0
    # the same view at 848x480 (read every n-th pixel) agrees
    big = CameraIntrinsics(530.0, 400.0, 424.0, 240.0, 848, 480)
    wide = cv2.resize(depth, (848, 480), interpolation=cv2.INTER_NEAREST)
    up_big = floor_normal(wide, big, t_wc)
    assert up_big is not None and _angle_deg(up_big, np.array([0.0, 0.0, 1.0])) < 2.0


def test_no_floor_in_view_gives_no_up() -> None:
    """Looking 35 degrees up (the floor just out of view) at the ceiling, or straight at a
    wall at arm's length with no floor in view: the horizontal surface faces down, or there
    is none; no guess."""
    depth, t_wc = _room_view(-35.0, 0.0, [CEILING, WALL_AHEAD, WALL_LEFT])
    assert (depth > 0).mean() > 0.9
    assert floor_normal(depth, CAM, t_wc) is None
    close_wall = ((1.0, 0.0, 0.0), 0.6)
    depth, t_wc = _room_view(0.0, 0.0, [close_wall, WALL_LEFT], height_m=1.5)
    assert floor_normal(depth, CAM, t_wc) is None
    assert floor_normal(np.zeros((120, 160), np.float32), CAM, t_wc) is None


def test_keyframes_agree_on_up_or_say_nothing() -> None:
    rng = np.random.default_rng(5)
    truth = Rotation.from_euler("x", 26, degrees=True).apply([0.0, 0.0, 1.0])
    jitter = Rotation.from_rotvec(rng.normal(0, np.radians(2), (9, 3)))
    good = list(jitter.apply(truth))
    bad = list(Rotation.random(4, random_state=2).apply([0.0, 0.0, 1.0]))
    est = up_from_floors(good + bad, looked=15)
    assert est is not None and est.signed and est.by == "the depth images"
    assert _angle_deg(est.up, truth) < 1.5
    assert "in 9 of 15 keyframes" in est.how
    assert up_from_floors(good[:2], looked=2) is None  # under 3 keyframes
    assert up_from_floors(good[:4] + bad, looked=20) is None  # 4 of 20 agree: under a third


def test_ingest_takes_up_from_the_floor_in_depth(tmp_path: Path) -> None:
    """A synthetic walk (Z up) ingested as X up: the keyframes' floors say so, and the
    recording fails with the axis to pass, leaving nothing behind (with world_up_check =
    warn, it is ingested with the warning); pose-only, the poses say so in a warning; as Z
    up, nothing is said."""
    rec = tmp_path / "walk.mcap"
    cfg = SynthConfig(duration_s=8.0, width=212, height=120, rgbd_hz=10.0, pose_hz=100.0)
    write_synthetic_recording(rec, cfg)

    def up_warnings(name: str, **kw) -> list[str]:
        r = ingest([rec], tmp_path / name, IngestConfig(**kw)).recordings[0]
        assert r.status == "done", r.reason
        return [w for w in r.warnings if w.startswith("world_up")]

    failed = ingest([rec], tmp_path / "x_fails", IngestConfig(world_up="+x"))
    (r,) = failed.recordings
    assert r.status == "failed" and not failed.ok
    assert "world_up +x is 90 degrees from the up the depth images suggest, +z" in r.reason
    assert "Pass --world-up +z" in r.reason and "--set world_up_check=warn" in r.reason
    assert not list((tmp_path / "x_fails").rglob("*.parquet"))
    # a forced re-ingest that fails the check leaves the recording as it was
    assert ingest([rec], tmp_path / "z_kept", IngestConfig()).ok
    before = snapshot(tmp_path / "z_kept")
    again = ingest([rec], tmp_path / "z_kept", IngestConfig(world_up="+x"), force=True)
    assert again.recordings[0].status == "failed"
    assert snapshot(tmp_path / "z_kept") == before
    (told,) = up_warnings("x", world_up="+x", world_up_check="warn")
    assert "from the up the depth images suggest, +z" in told
    assert "horizontal surfaces in 9 of 9 keyframes' depth" in told
    assert "Pass --world-up +z" in told
    (told,) = up_warnings("x_poses", world_up="+x", pose_only=True)
    assert "from the up the poses suggest, +z" in told
    assert up_warnings("z") == []


def test_sevenscenes_floor_says_y_down(tmp_path: Path) -> None:
    """The real sample's depth: its floor lies 26 degrees off -y (the world is its first
    camera's, pitched down), so -y is named and, configured, agrees."""
    src = real("sevenscenes_redkitchen")
    r = ingest([src], tmp_path / "fails", IngestConfig()).recordings[0]
    assert r.status == "failed" and "Pass --world-up -y" in r.reason
    r = ingest([src], tmp_path / "plain", IngestConfig(world_up_check="warn")).recordings[0]
    assert r.status == "done", r.reason
    (told,) = [w for w in r.warnings if w.startswith("world_up")]
    assert "the depth images suggest, -y (26 degrees off it" in told
    assert "Pass --world-up -y" in told
    fixed = ingest([src], tmp_path / "fixed", IngestConfig(world_up="-y")).recordings[0]
    assert not [w for w in fixed.warnings if "world_up" in w]


def test_tum_trajectory_is_turned_from_the_camera_into_the_body(tmp_path: Path) -> None:
    """TUM RGB-D ground truth: camera poses in the optical frame in a Z-up world. The body
    is x forward (the optical z), z up (the optical -y); the world stays as it is."""
    src = real("evo_pose_bags", "freiburg1_xyz-groundtruth.txt")
    r = ingest([src], tmp_path / "ds").recordings[0]
    assert r.status == "done", r.reason
    assert not [w for w in r.warnings if "world_up" in w]
    f = load_frames(tmp_path / "ds")
    raw = np.loadtxt(src, comments="#")
    cam = Slerp(raw[:, 0], Rotation.from_quat(raw[:, 4:8]))(f["t_ns"] / 1e9)
    body = Rotation.from_quat(f["orientation_xyzw"]).as_matrix()
    c = cam.as_matrix()
    np.testing.assert_allclose(body[:, :, 0], c[:, :, 2], atol=1e-6)  # forward = optical z
    np.testing.assert_allclose(body[:, :, 1], -c[:, :, 0], atol=1e-6)  # left = -optical x
    np.testing.assert_allclose(body[:, :, 2], -c[:, :, 1], atol=1e-6)  # up = -optical y
    assert body[:, 2, 2].mean() > 0.5  # the body stands up in the motion-capture world
    as_is = TumTrajectoryRecording(src, camera_poses=False)
    first = next(iter(as_is.messages())).data
    np.testing.assert_allclose(first.orientation_xyzw, raw[0, 4:8])


# --------------------------------------------------------------------------- walking
def _spans(n: int) -> np.ndarray:
    return np.zeros(n, np.int64)


def line_walk(speed_mps: float, seconds: float = 20.0):
    """A straight walk at `speed_mps` with a 3 cm gait bob at 1.8 Hz, 20 Hz, Z up."""
    t = np.arange(0.0, seconds, 1.0 / HZ)
    pos = np.stack([speed_mps * t, np.zeros_like(t), 1.3 + 0.03 * np.sin(2 * np.pi * 1.8 * t)], 1)
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (t.size, 1))
    return T0 + np.round(t * 1e9).astype(np.int64), pos, quat


@pytest.mark.parametrize(
    ("speed_mps", "expect"),
    [
        (1.3, None),
        (0.6, None),
        (2.45, "2.45 m/s, faster than a walk (0.5-2 m/s), 1.8x"),
        (0.25, "0.25 m/s, slower than a walk"),
        (130.0, "positions in centimetres"),
        (1300.0, "positions in millimetres"),
    ],
)
def test_speed_outside_a_walk_is_named(speed_mps: float, expect: str | None) -> None:
    t, pos, quat = line_walk(speed_mps)
    said = [w for w in check_walk(t, _spans(t.size), pos, quat) if "speed" in w]
    if expect is None:
        assert said == []
    else:
        assert len(said) == 1 and expect in said[0], said


def test_pauses_do_not_slow_the_median_speed() -> None:
    """A 1.3 m/s walk that stands still 60% of the time is still a walk."""
    t, pos, quat = loop_walk(seconds=30.0)
    stand = (np.arange(t.size) % 100) < 60
    held = pos.copy()
    for i in range(1, t.size):
        held[i] = held[i - 1] if stand[i] else held[i - 1] + (pos[i] - pos[i - 1])
    assert check_walk(t, _spans(t.size), held, quat) == []


def test_ethucy_sample_is_faster_than_a_walk(tmp_path: Path) -> None:
    src = real("ethucy", "eth", "test", "biwi_eth.txt")
    r = ingest([src], tmp_path / "ds").recordings[0]
    assert r.status == "done", r.reason
    (said,) = [w for w in r.warnings if "speed" in w]
    assert "2.48 m/s, faster than a walk" in said and "wrong rate" in said


def test_heading_flips_are_named_at_a_walks_rate_only() -> None:
    t, pos, quat = loop_walk()
    flipped = Rotation.from_quat(quat)
    turn = np.arange(t.size) >= 150  # the tracker comes back facing the other way
    flipped = np.where(turn[:, None], (Rotation.from_euler("z", np.pi) * flipped).as_quat(), quat)
    said = [w for w in check_walk(t, _spans(t.size), pos, flipped) if "heading" in w]
    assert len(said) == 1 and said[0].startswith("1 heading flip(s)")
    assert "degrees in 0.05 s, at 7.50 s" in said[0]
    # across a gap (another span) it is no flip
    spans = turn.astype(np.int64)
    assert not [w for w in check_walk(t, spans, pos, flipped) if "heading" in w]
    # at 2.5 Hz a person may turn that far between frames: not judged
    t4, pos4, quat4 = loop_walk(hz=2.5)
    flip4 = (Rotation.from_euler("z", np.pi) * Rotation.from_quat(quat4[20:])).as_quat()
    quat4 = np.concatenate([quat4[:20], flip4])
    assert not [w for w in check_walk(t4, _spans(t4.size), pos4, quat4) if "heading" in w]
    # a quick but real turn (90 degrees in 0.5 s) is no flip either
    yaw = np.where(np.arange(t.size) < 100, 0.0, np.minimum((np.arange(t.size) - 100) / 10, 1))
    turning = Rotation.from_euler("z", yaw[:, None] * np.pi / 2).as_quat()
    assert not [w for w in check_walk(t, _spans(t.size), pos, turning) if "heading" in w]


def test_a_pose_that_never_moves_is_named(tmp_path: Path) -> None:
    t = T0 + np.arange(201, dtype=np.int64) * 50_000_000
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (t.size, 1))
    rng = np.random.default_rng(3)
    jitter = np.array([1.0, 2.0, 1.2]) + rng.uniform(-0.004, 0.004, (t.size, 3))
    said = [w for w in check_walk(t, _spans(t.size), jitter, quat) if "never moves" in w]
    assert len(said) == 1 and "in 10.0 s it stays within 0.00" in said[0]
    assert "--static-pose" in said[0]
    # through ingest: odometry that stays put for 3 s
    path = tmp_path / "still.mcap"
    with camera_rig(path) as w:
        for i in range(301):
            add_odom(w, T0 + i * 10_000_000, np.array([2.0, 1.0, 1.2]))
    r = ingest([path], tmp_path / "ds", IngestConfig(pose_only=True)).recordings[0]
    assert r.status == "done", r.reason
    assert [w for w in r.warnings if w.startswith("the pose never moves: in 3.0 s")]


def test_a_synthetic_walk_raises_no_warning(tiny_mcap: Path, tmp_path: Path) -> None:
    r = ingest([tiny_mcap], tmp_path / "ds").recordings[0]
    assert r.status == "done", r.reason
    assert r.warnings == []


# --------------------------------------------------------------------------- world_up floor
def _floor_in(ds: Path) -> np.ndarray:
    """Up as the dataset's keyframes' floors show it, in the dataset's world."""
    kf = load_keyframes(ds, decode=True)
    normals = []
    for i in range(len(kf["t_ns"])):
        d = kf["depth_m"][i]
        cam = CameraIntrinsics(
            kf["fx"][i], kf["fy"][i], kf["cx"][i], kf["cy"][i], d.shape[1], d.shape[0]
        )
        n = floor_normal(d, cam, kf["T_world_camera"][i])
        if n is not None:
            normals.append(n)
    est = up_from_floors(normals, len(kf["t_ns"]))
    assert est is not None
    return est.up


def test_world_up_floor_levels_a_tilted_world(tmp_path: Path) -> None:
    """7-Scenes' world is its first camera's, pitched 26 degrees: -y leaves the floor 26
    degrees off level, `floor` turns it level (the keyframes' floor within a degree of +Z)."""
    src = real("sevenscenes_redkitchen")
    r = ingest([src], tmp_path / "floor", IngestConfig(world_up="floor")).recordings[0]
    assert r.status == "done", r.reason
    (told,) = [w for w in r.warnings if w.startswith("world levelled by the floor")]
    assert "from its -y axis" in told
    assert not [w for w in r.warnings if w.startswith("world_up")]
    lv = Dataset.open(tmp_path / "floor").markers()["sevenscenes_redkitchen"]["world_levelling"]
    assert lv["nearest_axis"] == "-y" and 20.0 < lv["degrees_from_axis"] < 33.0
    z = np.array([0.0, 0.0, 1.0])
    assert _angle_deg(_floor_in(tmp_path / "floor"), z) < 1.5
    ingest([src], tmp_path / "axis", IngestConfig(world_up="-y"))
    assert _angle_deg(_floor_in(tmp_path / "axis"), z) > 20.0


def test_world_up_floor_on_a_level_world_changes_nothing_that_matters(tmp_path: Path) -> None:
    """A synthetic walk (Z up, level): the levelling turns it by under a degree, said in its
    json and not warned of."""
    rec = tmp_path / "walk.mcap"
    write_synthetic_recording(
        rec, SynthConfig(duration_s=8.0, width=212, height=120, rgbd_hz=10.0, pose_hz=100.0)
    )
    r = ingest([rec], tmp_path / "floor", IngestConfig(world_up="floor")).recordings[0]
    assert r.status == "done", r.reason
    assert not [w for w in r.warnings if "level" in w or w.startswith("world_up")]
    lv = Dataset.open(tmp_path / "floor").markers()["walk"]["world_levelling"]
    assert lv["nearest_axis"] == "+z" and lv["degrees_from_axis"] < 1.0
    ingest([rec], tmp_path / "z", IngestConfig(world_up="+z"))
    a, b = load_frames(tmp_path / "floor"), load_frames(tmp_path / "z")
    za = Rotation.from_quat(a["orientation_xyzw"]).as_matrix()[:, :, 2]
    zb = Rotation.from_quat(b["orientation_xyzw"]).as_matrix()[:, :, 2]
    assert np.degrees(np.arccos(np.clip((za * zb).sum(1), -1, 1))).max() < 1.0


def test_world_up_floor_needs_depth(tmp_path: Path) -> None:
    src = real("sevenscenes_redkitchen")
    cfg = IngestConfig(world_up="floor", pose_only=True)
    r = ingest([src], tmp_path / "ds", cfg).recordings[0]
    assert r.status == "failed"
    assert "levels the world by the floor in the depth images" in r.reason
    assert "pose only" in r.reason and "--world-up +z, -y" in r.reason


def test_the_least_rotation_to_z() -> None:
    from egonav_data.pipeline.ingest import _to_z

    rng = np.random.default_rng(1)
    for up in [*rng.normal(size=(20, 3)), [0, 0, 1.0], [0, 0, -1.0], [1e-14, 0, 1.0]]:
        u = np.asarray(up, float) / np.linalg.norm(up)
        r = _to_z(u)
        np.testing.assert_allclose(r @ u, [0, 0, 1], atol=1e-12)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) > 0
        axis = np.cross(u, [0, 0, 1.0])
        if np.linalg.norm(axis) > 1e-9:  # least: it turns about u x z, which it keeps
            np.testing.assert_allclose(r @ axis, axis, atol=1e-9)


def test_a_tum_file_of_body_poses_is_read_as_it_is(tmp_path: Path) -> None:
    """tum_camera_poses false: a TUM-format file of body poses (x forward, z up: a walk along
    a circle) comes out with those orientations; by default it is taken for optical camera
    poses and turned (the body's x is then the file's z)."""
    t_ns, pos, quat = loop_walk(seconds=10.0)
    src = tmp_path / "body.txt"
    rows = np.column_stack([t_ns / 1e9, pos, quat])
    np.savetxt(src, rows, fmt="%.9f", header="timestamp tx ty tz qx qy qz qw")
    body = ingest([src], tmp_path / "body", IngestConfig(tum_camera_poses=False))
    assert body.ok, body.summary()
    f = load_frames(tmp_path / "body")
    want = Slerp(t_ns / 1e9, Rotation.from_quat(quat))(f["t_ns"] / 1e9)
    got = Rotation.from_quat(f["orientation_xyzw"])
    assert np.degrees((got.inv() * want).magnitude()).max() < 1e-4
    camera = ingest([src], tmp_path / "camera", IngestConfig())
    assert camera.ok
    g = Rotation.from_quat(load_frames(tmp_path / "camera")["orientation_xyzw"]).as_matrix()
    np.testing.assert_allclose(g[:, :, 0], want.as_matrix()[:, :, 2], atol=1e-6)
    # the new setting leaves the hash of every config at its default as it was
    assert IngestConfig().hash() == "8773f037ca526ce2"
    assert IngestConfig(tum_camera_poses=False).hash() != IngestConfig().hash()
    with pytest.raises(ConfigError, match="tum_camera_poses must be true or false"):
        IngestConfig(tum_camera_poses="no")  # type: ignore[arg-type]
