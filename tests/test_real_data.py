"""Ingest of every real recording in ../shared/data/real, checked on values."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Reader as Bag1Reader
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation, Slerp

from egonav_data import Dataset, IngestConfig, ingest, load_frames, load_keyframes, open_recording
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


RS_BAG = ("realsense_d435_single", "single_depth_color_640x480.bag")
RS_DEPTH = "/device_0/sensor_0/Depth_0/image/data"
RS_UNITS = "/device_0/sensor_0/option/Depth Units/value"


def _rs_bag(src: Path) -> dict[str, Any]:
    """What the rs-record bag holds, read with rosbags (not our reader): the depth unit, both
    camera matrices K, each stream's tf/0 extrinsic, the depth images' raw 16-bit values."""
    out: dict[str, Any] = {"depth": []}
    with AnyReader([src]) as r:
        for c, _t, raw in r.messages():
            kind = "depth" if "/Depth_0/" in c.topic else "color"
            if c.topic == RS_UNITS:
                out["unit"] = float(r.deserialize(raw, c.msgtype).data)
            elif c.topic.endswith("/info/camera_info"):
                m = r.deserialize(raw, c.msgtype)
                out[f"K_{kind}"] = np.asarray(m.K, np.float64).reshape(3, 3)
                out[f"size_{kind}"] = (int(m.width), int(m.height))
            elif c.topic.endswith("/tf/0"):
                tr = r.deserialize(raw, c.msgtype)
                q = tr.rotation
                t = np.eye(4)
                t[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
                t[:3, 3] = [tr.translation.x, tr.translation.y, tr.translation.z]
                out[f"tf_{kind}"] = t
            elif c.topic == RS_DEPTH:
                m = r.deserialize(raw, c.msgtype)
                out["depth"].append(np.frombuffer(m.data, np.uint16).reshape(m.height, m.width))
    # librealsense writes each stream's tf/0 as the extrinsic from the reference stream to it
    # (p_stream = R p_reference + t; rs2_extrinsics, column-major R as a quaternion): depth
    # into colour is colour's extrinsic after the inverse of depth's
    out["T_color_depth"] = out["tf_color"] @ np.linalg.inv(out["tf_depth"])
    return out


def _registered(
    depth_m: np.ndarray, k_depth: np.ndarray, k_color: np.ndarray, t_cd: np.ndarray, size
) -> np.ndarray:
    """Depth seen from the colour camera, by plain forward projection of each depth pixel's
    centre (nearest depth wins; 0 where none lands): the reference a registration must meet
    wherever both have a value."""
    w, h = size
    v, u = np.nonzero(depth_m > 0)
    z = depth_m[v, u]
    xyz = np.linalg.inv(k_depth) @ np.stack([u, v, np.ones_like(u)]).astype(np.float64) * z
    p = t_cd[:3, :3] @ xyz + t_cd[:3, 3:4]
    uvw = k_color @ p
    uc = np.round(uvw[0] / uvw[2]).astype(np.int64)
    vc = np.round(uvw[1] / uvw[2]).astype(np.int64)
    ok = (p[2] > 0) & (uc >= 0) & (uc < w) & (vc >= 0) & (vc < h)
    out = np.full(h * w, np.inf)
    np.minimum.at(out, vc[ok] * w + uc[ok], p[2][ok])
    out[np.isinf(out)] = 0.0
    return out.reshape(h, w)


def _agreement(got: np.ndarray, want: np.ndarray, tol_m: float) -> tuple[float, float]:
    """The share of pixels valid in both, and the share of those within `tol_m`."""
    both = (got > 0) & (want > 0)
    return float(both.mean()), float((np.abs(got - want)[both] <= tol_m).mean())


def test_rs_record_bag_intrinsics_depth_units_and_extrinsic(tmp_path: Path) -> None:
    src = real(*RS_BAG)
    bag = _rs_bag(src)
    with open_recording(src) as r:
        names = {t.name: t for t in r.topics()}
        assert names[RS_DEPTH].count == 2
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
    # keyframes are in the colour camera: its intrinsics (as rosbags reads them)
    k_color = bag["K_color"]
    assert (cam["fx"], cam["fy"], cam["cx"], cam["cy"]) == pytest.approx(
        (k_color[0, 0], k_color[1, 1], k_color[0, 2], k_color[1, 2]), abs=1e-9
    )
    assert (cam["width"], cam["height"]) == bag["size_color"]
    assert cam["depth_registered"] is True
    # the unit is the bag's float32 option (0.0010000000474974513), not the 0.001 fallback
    assert bag["unit"] != 0.001
    assert cam["depth_unit_m"] == pytest.approx(bag["unit"], rel=1e-12, abs=0)
    # the keyframe's depth is the first (paired) depth image in metres, registered into the
    # colour camera through the bag's extrinsic, and cleaned: where both have a value it is
    # the plain forward projection (to the PNG's millimetre); the unregistered image, or one
    # registered through the inverse or no extrinsic, misses that by centimetres
    k = load_keyframes(tmp_path / "ds", images=True)
    depth = decode_depth_png(k["depth_png_mm"][0]).astype(np.float64)
    assert depth.shape == (480, 640)
    assert (depth > 0).mean() > 0.7  # registration leaves no cracks between samples
    raw_m = bag["depth"][0] * bag["unit"]
    want = _registered(raw_m, bag["K_depth"], k_color, bag["T_color_depth"], bag["size_color"])
    both, close = _agreement(depth, want, 0.002)
    assert both > 0.25 and close > 0.99, (both, close)
    for wrong in (np.linalg.inv(bag["T_color_depth"]), np.eye(4)):
        other = _registered(raw_m, bag["K_depth"], k_color, wrong, bag["size_color"])
        assert _agreement(depth, other, 0.002)[1] < 0.5
    assert _agreement(depth, raw_m, 0.002)[1] < 0.5


def _copy_rs_bag_with_depth_unit(src: Path, dst: Path, unit: float) -> None:
    """The rs-record bag rewritten by rosbags' writer (lz4 chunks of 64 KiB), every message
    unchanged but the Depth Units option, set to `unit`."""
    store = get_typestore(Stores.ROS1_NOETIC)
    float32 = store.types["std_msgs/msg/Float32"]
    writer = Bag1Writer(dst)
    writer.chunk_threshold = 64 * 1024
    writer.set_compression(Bag1Writer.CompressionFormat.LZ4)
    with Bag1Reader(src) as reader, writer:
        conns = {
            c.id: writer.add_connection(
                c.topic,
                c.msgtype,
                msgdef=c.msgdef.data,
                md5sum=c.digest,
                callerid=c.ext.callerid,
                latching=c.ext.latching,
            )
            for c in reader.connections
        }
        for c, t, data in reader.messages():
            if c.topic == RS_UNITS:
                data = store.serialize_ros1(float32(data=unit), "std_msgs/msg/Float32")
            writer.write(conns[c.id], t, bytes(data))


def test_rs_record_depth_unit_is_the_bags_own(tmp_path: Path) -> None:
    """A bag whose Depth Units option says 0.1 mm (as a D405 records): its depth is read in
    that unit, ten times finer than the 0.001 m a bag without the option gets; a unit in the
    config overrides the bag's."""
    src = tmp_path / "d405_units.bag"
    _copy_rs_bag_with_depth_unit(real(*RS_BAG), src, 0.0001)
    bag = _rs_bag(src)
    assert bag["unit"] == pytest.approx(1e-4, rel=1e-6)
    cfg = IngestConfig(static_pose=True, color_depth_tolerance_s=0.11)
    raw = bag["depth"][0]
    # the bag's unit (to the PNG's 0.5 mm); then one in the config, which wins over the bag's
    for name, c, unit, tol_m in (
        ("ds", cfg, bag["unit"], 0.0011),
        ("ds2", cfg.replace(depth_unit_m=0.002), 0.002, 0.002),
    ):
        rec = _one(ingest([src], tmp_path / name, c))
        marker = Dataset.open(tmp_path / name).marker(rec.recording_id)
        assert marker is not None
        assert marker["camera"]["depth_unit_m"] == pytest.approx(unit, rel=1e-12, abs=0)
        depth = decode_depth_png(load_keyframes(tmp_path / name, images=True)["depth_png_mm"][0])
        # the raw values in that unit: 0.1 mm makes the 1.5 m of the original bag 15 cm
        assert 1.0 < np.median(depth[depth > 0]) / (np.median(raw[raw > 0]) * unit) < 1.3
        want = _registered(raw * unit, bag["K_depth"], bag["K_color"], bag["T_color_depth"],
                           bag["size_color"])  # fmt: skip
        both, close = _agreement(depth.astype(np.float64), want, tol_m)
        assert both > 0.2 and close > 0.99, (name, both, close)


def test_rs_record_depth_to_color_extrinsic() -> None:
    from egonav_data.pipeline.ingest import _cameras, _scan
    from egonav_data.recording.roles import resolve_roles
    from egonav_data.types import DropCounts

    src = real(*RS_BAG)
    bag = _rs_bag(src)
    cfg = IngestConfig(static_pose=True)
    with open_recording(src) as r:
        roles = resolve_roles(r.topics(), cfg, r.extras(), str(src))
        assert roles.depth == RS_DEPTH
        assert roles.color == "/device_0/sensor_1/Color_0/image/data"
        assert roles.depth_units == RS_UNITS
        scan = _scan(r, roles, cfg, DropCounts(), None)
        cams = _cameras(scan, roles, cfg, r, "", str(src))
    for got, k in ((cams.depth, bag["K_depth"]), (cams.camera, bag["K_color"])):
        assert (got.fx, got.fy, got.cx, got.cy) == pytest.approx(
            (k[0, 0], k[1, 1], k[0, 2], k[1, 2]), abs=1e-9
        )
    t_cd = cams.t_camera_depth
    assert t_cd is not None
    # depth -> colour exactly as librealsense defines it, and not the identity: the factory
    # calibration's 14 mm baseline and its small rotation
    np.testing.assert_allclose(t_cd, bag["T_color_depth"], atol=1e-9)
    assert np.linalg.norm(t_cd[:3, 3]) > 0.01
    angle = np.degrees(np.linalg.norm(Rotation.from_matrix(t_cd[:3, :3]).as_rotvec()))
    assert angle > 0.5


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
    """The ROS 1 tf bag as ROS 2 CDR in MCAP, decoded by rosbags and written by the
    mcap-ros2-support writer (lz4 chunks of 4 KiB, unlike our writer's zstd MiB)."""
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer as McapRos2Writer

    msgdef, _ = get_typestore(Stores.ROS2_HUMBLE).generate_msgdef(
        "tf2_msgs/msg/TFMessage", ros_version=2
    )
    with out.open("wb") as fh, AnyReader([bag]) as r:
        w = McapRos2Writer(fh, chunk_size=4096, compression=CompressionType.LZ4)
        schema = w.register_msgdef("tf2_msgs/msg/TFMessage", msgdef)
        for c, t, raw in r.messages():
            m = r.deserialize(raw, c.msgtype)
            transforms = [
                {
                    "header": {
                        "stamp": {"sec": s.header.stamp.sec, "nanosec": s.header.stamp.nanosec},
                        "frame_id": s.header.frame_id,
                    },
                    "child_frame_id": s.child_frame_id,
                    "transform": {
                        "translation": {k: getattr(s.transform.translation, k) for k in "xyz"},
                        "rotation": {k: getattr(s.transform.rotation, k) for k in "xyzw"},
                    },
                }
                for s in m.transforms
            ]
            w.write_message(c.topic, schema, {"transforms": transforms}, log_time=t)
        w.finish()


def _tf_edges(src: Path, topics: tuple[str, str]) -> tuple[dict, dict]:
    """Every tf edge of a recording, read with rosbags (a bag) or the mcap library (an MCAP):
    static ones as 4x4 matrices, moving ones as (header stamps ns, positions, quaternions)."""
    static: dict[tuple[str, str], np.ndarray] = {}
    samples: dict[tuple[str, str], list] = {}

    def add(topic: str, msg: Any) -> None:
        for s in msg.transforms:
            edge = (s.header.frame_id.lstrip("/"), s.child_frame_id.lstrip("/"))
            tr, q = s.transform.translation, s.transform.rotation
            row = (s.header.stamp.sec * 10**9 + s.header.stamp.nanosec, tr.x, tr.y, tr.z,
                   q.x, q.y, q.z, q.w)  # fmt: skip
            if topic == topics[1]:
                t = np.eye(4)
                t[:3, :3] = Rotation.from_quat(row[4:]).as_matrix()
                t[:3, 3] = row[1:4]
                static[edge] = t
            else:
                samples.setdefault(edge, []).append(row)

    if src.suffix == ".mcap":
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        with src.open("rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            for _s, ch, _m, msg in reader.iter_decoded_messages(topics=list(topics)):
                add(ch.topic, msg)
    else:
        with AnyReader([src]) as r:
            for c, _t, raw in r.messages([c for c in r.connections if c.topic in topics]):
                add(c.topic, r.deserialize(raw, c.msgtype))
    dynamic = {}
    for edge, rows in samples.items():
        a = np.array(sorted(rows))
        dynamic[edge] = (a[:, 0].astype(np.int64), a[:, 1:4], a[:, 4:8])
    return static, dynamic


def _compose_chain(
    static: dict, dynamic: dict, chain: list[tuple[str, str]], grid_t_ns: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """T_first_last of a parent -> child chain at the grid times, composed here with scipy:
    as a tf pose is defined (docs/ingest.md, TfTree.track), the densest moving edge sets the
    sample times, every other moving edge is interpolated at them (scipy's Slerp, numpy's
    interp; held past its ends), and the composed samples are interpolated onto the grid
    (linear in position, slerp in rotation)."""
    moving = [e for e in chain if e in dynamic]
    lead = max(moving, key=lambda e: dynamic[e][0].size)
    t = dynamic[lead][0]
    rot = Rotation.identity(t.size)
    pos = np.zeros((t.size, 3))
    for edge in chain:
        if edge in static:
            r_e = Rotation.from_matrix(np.repeat(static[edge][None, :3, :3], t.size, axis=0))
            p_e = np.repeat(static[edge][None, :3, 3], t.size, axis=0)
        else:
            te, pe, qe = dynamic[edge]
            te, first = np.unique(te[::-1], return_index=True)  # the last of equal stamps
            pe, qe = pe[::-1][first], qe[::-1][first]
            tc = np.clip(t, te[0], te[-1])
            r_e = Slerp(te.astype(np.float64), Rotation.from_quat(qe))(tc.astype(np.float64))
            p_e = np.stack([np.interp(tc, te, pe[:, k]) for k in range(3)], axis=1)
        pos = pos + rot.apply(p_e)
        rot = rot * r_e
    rel = (t - t[0]).astype(np.float64)
    g = np.clip((grid_t_ns - t[0]).astype(np.float64), 0.0, rel[-1])  # held past the ends
    grid_pos = np.stack([np.interp(g, rel, pos[:, k]) for k in range(3)], axis=1)
    return grid_pos, Slerp(rel, rot)(g).as_quat()


def _assert_same_poses(f: dict, pos: np.ndarray, quat: np.ndarray, atol_m: float) -> None:
    np.testing.assert_allclose(f["position_m"], pos, atol=atol_m)
    dots = np.abs(np.sum(f["orientation_xyzw"] * quat, axis=1))
    assert np.degrees(2 * np.arccos(np.clip(dots, 0, 1))).max() < 1e-4


def test_tf_chain_matches_composed_transforms(tmp_path: Path) -> None:
    bag = real("evo_pose_bags", "tf_example.bag")
    _one(ingest([bag], tmp_path / "ds", IngestConfig(pose_only=True)))
    marker = Dataset.open(tmp_path / "ds").markers()["tf_example"]
    assert marker["roles"]["pose"] == "/tf"
    f = load_frames(tmp_path / "ds")
    # odom (the root) -> base_footprint (moving) -> base_link (static): the tree's leaf
    static, dynamic = _tf_edges(bag, ("/tf", "/tf_static"))
    chain = [("odom", "base_footprint"), ("base_footprint", "base_link")]
    assert set(static) == {chain[1]} and set(dynamic) == {chain[0]}
    pos, quat = _compose_chain(static, dynamic, chain, f["t_ns"])
    _assert_same_poses(f, pos, quat, 1e-9)
    # planar robot: odom -> base_link keeps a constant height and stays level
    z_axes = Rotation.from_quat(f["orientation_xyzw"]).as_matrix()[:, :, 2]
    assert np.all(z_axes[:, 2] > 0.99)
    assert np.ptp(f["position_m"][:, 2]) < 0.05


def test_tf_chain_of_four_edges_two_moving(tmp_path: Path) -> None:
    """nav2's tree: map -> odom (localisation) -> base_link (odometry) -> shell_link ->
    rplidar_link (static: 9.4 cm up, then 4 cm back, 9.9 cm up and turned 90 degrees). The
    lidar's pose is the chain composed; leaving out any edge moves it by centimetres or more."""
    src = real("evo_pose_bags", "nav2_turtlebot.mcap")
    cfg = IngestConfig(
        pose_only=True, topics={"pose": "/tf"}, world_frame="map", pose_frame="rplidar_link"
    )
    _one(ingest([src], tmp_path / "ds", cfg))
    f = load_frames(tmp_path / "ds")
    static, dynamic = _tf_edges(src, ("/tf", "/tf_static"))
    chain = [
        ("map", "odom"),
        ("odom", "base_link"),
        ("base_link", "shell_link"),
        ("shell_link", "rplidar_link"),
    ]
    assert all(e in dynamic for e in chain[:2]) and all(e in static for e in chain[2:])
    assert len(f["t_ns"]) > 1000
    pos, quat = _compose_chain(static, dynamic, chain, f["t_ns"])
    _assert_same_poses(f, pos, quat, 1e-6)
    # each edge counts: the chain without one of them is elsewhere
    for k in range(len(chain)):
        part_pos, _ = _compose_chain(static, dynamic, chain[:k] + chain[k + 1 :], f["t_ns"])
        assert np.abs(f["position_m"] - part_pos).max() > 0.03, chain[k]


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
