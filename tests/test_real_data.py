"""Ingest of every real recording in ../shared/data/real, checked on values."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from egonav_data import Dataset, IngestConfig, ingest, load_frames, load_keyframes, open_recording
from egonav_data.recording.decode import Deserializer, decode_transforms
from egonav_data.recording.writers import RecordingWriter
from egonav_data.stages.depth import decode_depth_png
from egonav_data.store.layout import decode_color_jpeg

from .conftest import assert_keyframe_rule, real

STEP_NS = 50_000_000


def _one(report):
    assert len(report.recordings) == 1, report.summary()
    rec = report.recordings[0]
    assert rec.status == "done", rec.reason
    return rec


def _path_length(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def test_sevenscenes_frames_path_and_keyframe_rule(tmp_path: Path) -> None:
    src = real("sevenscenes_redkitchen")
    rec = _one(ingest([src], tmp_path / "ds", IngestConfig(world_up="-y")))
    f = load_frames(tmp_path / "ds")
    k = load_keyframes(tmp_path / "ds")
    # 20 Hz over frames 0..995 at 30 Hz: 33.17 s
    assert np.all(np.diff(f["t_ns"]) == STEP_NS)
    assert rec.frames == len(f["t_ns"]) == 664
    assert _path_length(f["position_m"]) == pytest.approx(6.8, abs=0.15)
    # world up: the body's z axis (the cameras' -y) points up on average
    z_axes = Rotation.from_quat(f["orientation_xyzw"]).as_matrix()[:, :, 2]
    mean_z = z_axes.mean(axis=0) / np.linalg.norm(z_axes.mean(axis=0))
    assert mean_z[2] > np.cos(np.radians(25))
    # keyframes: the first frame, then the first frame with images after the rule fires
    t_wc = k["T_world_camera"]
    assert k["frame_index"][0] == 0
    assert len(t_wc) == rec.keyframes >= 10
    # 7-Scenes here has images at 6 Hz: a keyframe may come up to 4 grid frames late
    assert_keyframe_rule(f, k, max_late=4)
    assert np.array_equal(np.flatnonzero(f["is_keyframe"]), k["frame_index"])
    assert f["keyframe_index"][0] == 0 and f["keyframe_index"][-1] == len(t_wc) - 1
    # intrinsics and images
    assert np.all(k["fx"] == 585.0) and np.all(k["width"] == 640)
    kk = load_keyframes(tmp_path / "ds", images=True)
    rgb = decode_color_jpeg(kk["color_jpeg"][0])
    depth = decode_depth_png(kk["depth_png_mm"][0])
    assert rgb.shape == (480, 640, 3) and depth.shape == (480, 640)
    valid = depth[depth > 0]
    assert 0.3 < np.median(valid) < 6.0  # a kitchen, in metres


def test_rs_record_bag_intrinsics_depth_units_and_extrinsic(tmp_path: Path) -> None:
    src = real("realsense_d435_single", "single_depth_color_640x480.bag")
    with open_recording(src) as r:
        names = {t.name: t for t in r.topics()}
        assert names["/device_0/sensor_0/Depth_0/image/data"].count == 2
        assert names["/device_0/sensor_1/Color_0/image/data"].count == 1
    # its colour and depth are 0.1 s apart: with the default pairing bound no keyframe, and why
    near = _one(ingest([src], tmp_path / "tight", IngestConfig(static_pose=True)))
    assert near.keyframes == 0 and near.unpaired_depth == 2
    assert any("color_depth_tolerance_s" in w and "0.102 s apart" in w for w in near.warnings)
    cfg = IngestConfig(static_pose=True, color_depth_tolerance_s=0.11)
    rec = _one(ingest([src], tmp_path / "ds", cfg))
    assert rec.keyframes == 1 and rec.unpaired_depth == 1
    marker = Dataset.open(tmp_path / "ds").marker(rec.recording_id)
    assert marker is not None
    cam = marker["camera"]
    # keyframes are in the colour camera: its intrinsics, depth registered into it
    assert cam["fx"] == pytest.approx(613.2037, abs=1e-3)
    assert cam["fy"] == pytest.approx(613.4193, abs=1e-3)
    assert cam["cx"] == pytest.approx(319.9388, abs=1e-3)
    assert (cam["width"], cam["height"]) == (640, 480)
    assert cam["depth_registered"] is True
    assert cam["depth_unit_m"] == pytest.approx(0.001, rel=1e-6)
    # depth in metres: the raw 16-bit image times the bag's depth unit, then registered into
    # the colour camera and cleaned, is what the keyframe holds (to the PNG's millimetre)
    raw = _raw_depth_m(src)
    assert np.median(raw[raw > 0]) == pytest.approx(1.471, abs=1e-6)
    k = load_keyframes(tmp_path / "ds", images=True)
    depth = decode_depth_png(k["depth_png_mm"][0])
    assert depth.shape == (480, 640)
    assert (depth > 0).mean() > 0.7  # registration leaves no cracks between samples
    assert 1.0 < np.median(depth[depth > 0]) < 2.0


def _raw_depth_m(src: Path) -> np.ndarray:
    from egonav_data.recording.decode import decode_depth

    with open_recording(src) as r:
        msg = next(r.messages(["/device_0/sensor_0/Depth_0/image/data"]))
        return decode_depth(msg, 0.001)


def test_rs_record_depth_to_color_extrinsic() -> None:
    from egonav_data.pipeline.ingest import _cameras, _scan
    from egonav_data.recording.roles import resolve_roles
    from egonav_data.types import DropCounts

    src = real("realsense_d435_single", "single_depth_color_640x480.bag")
    cfg = IngestConfig(static_pose=True)
    with open_recording(src) as r:
        roles = resolve_roles(r.topics(), cfg, r.extras(), str(src))
        assert roles.depth == "/device_0/sensor_0/Depth_0/image/data"
        assert roles.color == "/device_0/sensor_1/Color_0/image/data"
        assert roles.depth_units == "/device_0/sensor_0/option/Depth Units/value"
        scan = _scan(r, roles, cfg, DropCounts(), None)
        cams = _cameras(scan, roles, cfg, r, "", str(src))
    assert cams.depth.fx == pytest.approx(390.4315, abs=1e-3)
    assert cams.camera.fx == pytest.approx(613.2037, abs=1e-3)
    t_cd = cams.t_camera_depth
    assert t_cd is not None
    np.testing.assert_allclose(t_cd[:3, 3], [0.014311, 0.000602, 0.000611], atol=1e-5)
    angle = np.degrees(np.linalg.norm(Rotation.from_matrix(t_cd[:3, :3]).as_rotvec()))
    assert 0.5 < angle < 1.5  # the factory calibration's small rotation


def test_pose_bags_same_trajectory_ros1_ros2_and_mcap(tmp_path: Path) -> None:
    bag = real("evo_pose_bags", "tf_example.bag")
    folder = real("evo_pose_bags", "tf_example")
    mcap = tmp_path / "tf_example_copy.mcap"
    _ros1_tf_bag_to_mcap(bag, mcap)
    cfg = IngestConfig(pose_only=True)
    report = ingest([bag, folder, mcap], tmp_path / "ds", cfg)
    assert report.ok, report.summary()
    ids = Dataset.open(tmp_path / "ds").recording_ids()
    assert len(ids) == 3
    frames = [load_frames(tmp_path / "ds", [i]) for i in ids]
    ref = frames[0]
    assert len(ref["t_ns"]) > 900  # 52 s at 20 Hz
    for other in frames[1:]:
        np.testing.assert_array_equal(other["t_ns"], ref["t_ns"])
        np.testing.assert_allclose(other["position_m"], ref["position_m"], atol=1e-9)
        np.testing.assert_allclose(
            np.abs(np.sum(other["orientation_xyzw"] * ref["orientation_xyzw"], axis=1)),
            1.0,
            atol=1e-9,
        )
    # the robot moved: a few metres in the plane
    assert _path_length(ref["position_m"]) > 1.0


def _ros1_tf_bag_to_mcap(bag: Path, out: Path) -> None:
    """Rewrite a ROS 1 tf bag as ROS 2 CDR in MCAP with our writer."""
    de = Deserializer()
    with open_recording(bag) as r, RecordingWriter(out, "mcap") as w:
        de.definitions = r.definitions()
        for msg in r.messages():
            edges = [
                (s.frame_id, s.child_frame_id, np.array(s.position_m), np.array(s.orientation_xyzw))
                for s in decode_transforms(de, msg, "header")
            ]
            stamp = decode_transforms(de, msg, "header")[0].t_ns
            w.add(msg.topic, "tf2_msgs/msg/TFMessage", msg.log_time_ns, w.msgs.tf(stamp, edges))


def test_tf_chain_matches_composed_transforms(tmp_path: Path) -> None:
    bag = real("evo_pose_bags", "tf_example.bag")
    _one(ingest([bag], tmp_path / "ds", IngestConfig(pose_only=True)))
    marker = Dataset.open(tmp_path / "ds").markers()["tf_example"]
    assert marker["roles"]["pose"] == "/tf"
    f = load_frames(tmp_path / "ds")
    # planar robot: odom -> base_link keeps a constant height and stays level
    z_axes = Rotation.from_quat(f["orientation_xyzw"]).as_matrix()[:, :, 2]
    assert np.all(z_axes[:, 2] > 0.99)
    assert np.ptp(f["position_m"][:, 2]) < 0.05


def test_ros_example_bag_needs_a_pose_topic_and_then_reads_it(tmp_path: Path) -> None:
    bag = real("evo_pose_bags", "ROS_example.bag")
    report = ingest([bag], tmp_path / "ds", IngestConfig(pose_only=True))
    r = report.recordings[0]
    assert r.status == "failed"
    for name in ("groundtruth", "ORB-SLAM", "S-PTAM", "--topic pose="):
        assert name in r.reason
    cfg = IngestConfig(pose_only=True, topics={"pose": "groundtruth"})
    rec = _one(ingest([bag], tmp_path / "ds2", cfg))
    f = load_frames(tmp_path / "ds2")
    assert rec.frames == len(f["t_ns"]) > 10_000
    # 20 Hz inside every segment, never across a gap
    for seg in np.unique(f["segment_id"]):
        t = f["t_ns"][f["segment_id"] == seg]
        assert np.all(np.diff(t) == STEP_NS)


def test_nav2_mcap_picks_odometry_and_agrees_with_tf(tmp_path: Path) -> None:
    src = real("evo_pose_bags", "nav2_turtlebot.mcap")
    rec = _one(ingest([src], tmp_path / "a", IngestConfig(pose_only=True)))
    marker = Dataset.open(tmp_path / "a").marker(rec.recording_id)
    assert marker is not None and marker["roles"]["pose"] == "/odom"
    f = load_frames(tmp_path / "a")
    speed = np.linalg.norm(f["velocity_mps"], axis=1)
    assert 0.05 < np.median(speed[speed > 0.01]) < 1.0  # a turtlebot
    tf_cfg = IngestConfig(
        pose_only=True, topics={"pose": "/tf"}, world_frame="odom", pose_frame="base_footprint"
    )
    _one(ingest([src], tmp_path / "b", tf_cfg))
    g = load_frames(tmp_path / "b")
    common, ia, ib = np.intersect1d(f["t_ns"], g["t_ns"], return_indices=True)
    assert common.size > 1000
    err = np.linalg.norm(f["position_m"][ia] - g["position_m"][ib], axis=1)
    assert np.median(err) < 0.02


def test_tum_trajectory_matches_the_file(tmp_path: Path) -> None:
    src = real("evo_pose_bags", "freiburg1_xyz-groundtruth.txt")
    rec = _one(ingest([src], tmp_path / "ds"))
    f = load_frames(tmp_path / "ds")
    raw = np.loadtxt(src, comments="#")
    t = f["t_ns"] / 1e9
    assert rec.keyframes == 0
    assert len(t) == pytest.approx((raw[-1, 0] - raw[0, 0]) * 20, abs=2)
    for k in range(3):
        np.testing.assert_allclose(
            f["position_m"][:, k], np.interp(t, raw[:, 0], raw[:, 1 + k]), atol=1e-6
        )


def test_ethucy_tracks_keep_every_pedestrian(tmp_path: Path) -> None:
    src = real("ethucy", "eth", "test", "biwi_eth.txt")
    rec = _one(ingest([src], tmp_path / "ds"))
    f = load_frames(tmp_path / "ds")
    raw = np.loadtxt(src)
    assert len(np.unique(f["track_id"])) == len(np.unique(raw[:, 1]))
    assert rec.segments >= len(np.unique(raw[:, 1])) - 5  # one-sample tracks give no frame
    # at annotated times the frames hold the annotated positions
    ped = raw[raw[:, 1] == raw[0, 1]]
    track = f["track_id"] == 0
    t_ns = np.round(ped[:, 0] / 25.0 * 1e9).astype(np.int64)
    idx = np.searchsorted(f["t_ns"][track], t_ns)
    np.testing.assert_allclose(f["position_m"][track][idx, :2], ped[:, 2:4], atol=1e-9)
    # heading follows the direction of travel
    v = f["velocity_mps"][track]
    fwd = Rotation.from_quat(f["orientation_xyzw"][track]).as_matrix()[:, :, 0]
    moving = np.linalg.norm(v[:, :2], axis=1) > 0.3
    cos = np.sum(fwd[moving, :2] * v[moving, :2], axis=1) / np.linalg.norm(v[moving, :2], axis=1)
    assert np.median(cos) > 0.9


@pytest.mark.slow
def test_every_real_recording_ingests(tmp_path: Path) -> None:
    """The whole sample folder in one batch: only the rs-record bag (no pose) and the bag with
    three pose topics fail, each for its stated reason."""
    root = real()
    report = ingest([root], tmp_path / "ds", IngestConfig(pose_only=True), workers=2)
    failed = {Path(r.source).name: r.reason for r in report.by_status("failed")}
    assert set(failed) == {"single_depth_color_640x480.bag", "ROS_example.bag"}
    assert "no pose topic" in failed["single_depth_color_640x480.bag"]
    assert "--static-pose" in failed["single_depth_color_640x480.bag"]
    assert "could be the pose stream" in failed["ROS_example.bag"]
    done = report.by_status("done")
    assert len(done) >= 70  # 74 ETH/UCY splits, 7-Scenes, TUM, three evo forms
    assert all(r.frames > 0 for r in done)
