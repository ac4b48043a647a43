"""Readers: the file that hashes itself as it is read; recordings other writers made (a ROS 1
bag of bz2 chunks, a ROS 2 bag in MCAP storage, both by rosbags); TUM RGB-D folders."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from egonav_data import ingest, load_frames, load_keyframes
from egonav_data.recording.base import HashingFile
from egonav_data.stages.depth import decode_depth_png
from egonav_data.store.layout import decode_color_jpeg


@pytest.mark.parametrize("threaded", [True, False])
def test_hashing_file_digest_whatever_was_read(tmp_path: Path, threaded: bool) -> None:
    data = np.random.default_rng(0).integers(0, 256, 3_000_000, dtype=np.uint8).tobytes()
    path = tmp_path / "f.bin"
    path.write_bytes(data)
    want = hashlib.sha256(data).hexdigest()
    patterns = [
        [
            ("read", 1000),
            ("read", 500_000),
            ("seek", 2_900_000),
            ("read", 50),
            ("seek", 10),
            ("read", 2_000),
            ("seek", 501_000),
            ("read", 1_000_000),
        ],  # in order, jumps, overlap
        [("seek", 100), ("read", 10)],  # nothing hashed in order
        [("read", 5_000_000)],  # all at once
    ]
    for ops in patterns:
        f = HashingFile(path, threaded)
        for op, n in ops:
            if op == "read":
                f.read(n)
            else:
                f.seek(n)
        pos = f.tell()
        assert f.hexdigest() == want
        assert f.tell() == pos  # the reader's position is kept
        f.close()


def test_marker_holds_the_sources_sha256(tiny_recordings: dict[str, Path], tmp_path: Path) -> None:
    ingest([tiny_recordings["mcap"], tiny_recordings["ros1-bag"]], tmp_path / "ds")
    for src, rid in (
        (tiny_recordings["mcap"], "walk.mcap"),
        (tiny_recordings["ros1-bag"], "walk.bag"),
    ):
        marker = json.loads((tmp_path / "ds/meta/recordings" / f"{rid}.json").read_text())
        assert marker["source_sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()


# --------------------------------------------------------------------------- other writers
T0 = 1_700_000_000_000_000_000
T_BODY_CAMERA = np.array(
    [[0.0, 0.0, 1.0, 0.1], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.3], [0.0, 0.0, 0.0, 1.0]]
)
"""The rig of the recordings below: an optical camera 0.1 m ahead of and 0.3 m above the
body's origin, looking along its +X."""


def _body(t_s: np.ndarray) -> tuple[np.ndarray, Rotation]:
    """The walk of the recordings below: 1 m/s along x, swaying in y, turning slowly."""
    t_s = np.asarray(t_s, np.float64)
    pos = np.stack([t_s, 0.2 * np.sin(t_s), np.full_like(t_s, 1.2)], axis=-1)
    yaw = 0.1 * t_s
    return pos, Rotation.from_rotvec(np.stack([0 * yaw, 0 * yaw, yaw], axis=-1))


def _frame_images(i: int) -> tuple[np.ndarray, np.ndarray]:
    """Image pair i: a flat colour of its own (32x24 rgb8) and flat depth (16UC1 mm)."""
    return np.full((24, 32, 3), (10 * i, 200 - 10 * i, 77), np.uint8), np.full(
        (24, 32), 1500 + 100 * i, np.uint16
    )


def _write_with_rosbags(path: Path, container: str) -> None:
    """3 s of the walk as a robot records it, every message built and written by rosbags:
    odometry at 50 Hz, colour, depth and camera_info at 5 Hz, the camera on /tf_static.
    `ros1-bz2`: a ROS 1 bag of bz2 chunks of 16 KiB; `ros2-mcap`: a ROS 2 bag folder in
    MCAP storage (rosbag2's default since Iron), format version 9."""
    from rosbags.rosbag1 import Writer as Bag1Writer
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Bag2Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ros1 = container == "ros1-bz2"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in store.types:
        store.register(
            get_types_from_msg(
                "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
            )
        )
    T = store.types

    def header(t_ns: int, frame: str) -> Any:
        stamp = T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        extra = {"seq": 0} if ros1 else {}
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame, **extra)

    def vec(v: np.ndarray, kind: str = "Vector3") -> Any:
        return T[f"geometry_msgs/msg/{kind}"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def quat(q: np.ndarray) -> Any:
        return T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])

    def image(t_ns: int, a: np.ndarray, encoding: str) -> Any:
        return T["sensor_msgs/msg/Image"](
            header=header(t_ns, "cam"),
            height=a.shape[0],
            width=a.shape[1],
            encoding=encoding,
            is_bigendian=0,
            step=a.strides[0],
            data=np.frombuffer(a.tobytes(), np.uint8),
        )

    def info(t_ns: int) -> Any:
        k = np.array([30.0, 0, 16, 0, 30, 12, 0, 0, 1])
        p = np.array([30.0, 0, 16, 0, 0, 30, 12, 0, 0, 0, 1, 0])
        names = ("D", "K", "R", "P") if ros1 else ("d", "k", "r", "p")
        roi = T["sensor_msgs/msg/RegionOfInterest"](
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        mats = dict(zip(names, (np.zeros(5), k, np.eye(3).reshape(-1), p), strict=True))
        return T["sensor_msgs/msg/CameraInfo"](
            header=header(t_ns, "cam"), height=24, width=32, distortion_model="plumb_bob",
            binning_x=0, binning_y=0, roi=roi, **mats,
        )  # fmt: skip

    cov = np.zeros(36)
    messages: list[tuple[str, str, int, Any]] = []
    tf = T["geometry_msgs/msg/TransformStamped"](
        header=header(T0, "base_link"),
        child_frame_id="cam",
        transform=T["geometry_msgs/msg/Transform"](
            translation=vec(T_BODY_CAMERA[:3, 3]),
            rotation=quat(Rotation.from_matrix(T_BODY_CAMERA[:3, :3]).as_quat()),
        ),
    )
    messages.append(
        ("/tf_static", "tf2_msgs/msg/TFMessage", T0, T["tf2_msgs/msg/TFMessage"](transforms=[tf]))
    )
    for i in range(151):
        t_s = i / 50
        t_ns = T0 + i * 20_000_000
        pos, rot = _body(t_s)
        pose = T["geometry_msgs/msg/Pose"](
            position=vec(pos, "Point"), orientation=quat(rot.as_quat())
        )
        twist = T["geometry_msgs/msg/Twist"](linear=vec(np.zeros(3)), angular=vec(np.zeros(3)))
        odom = T["nav_msgs/msg/Odometry"](
            header=header(t_ns, "odom"),
            child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov),
        )
        messages.append(("/odom", "nav_msgs/msg/Odometry", t_ns, odom))
        if i % 10 == 0:
            rgb, depth = _frame_images(i // 10)
            messages += [
                ("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", t_ns, info(t_ns)),
                ("/camera/color/image_raw", "sensor_msgs/msg/Image", t_ns,
                 image(t_ns, rgb, "rgb8")),
                ("/camera/depth/image_rect_raw", "sensor_msgs/msg/Image", t_ns,
                 image(t_ns, depth, "16UC1")),
            ]  # fmt: skip
    if ros1:
        writer: Any = Bag1Writer(path)
        writer.chunk_threshold = 16 * 1024
        writer.set_compression(Bag1Writer.CompressionFormat.BZ2)
    else:
        writer = Bag2Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    conns: dict[str, Any] = {}
    with writer:
        for topic, msgtype, t_ns, msg in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
            data = store.serialize_ros1(msg, msgtype) if ros1 else store.serialize_cdr(msg, msgtype)
            writer.write(conns[topic], t_ns, data)


@pytest.mark.parametrize("container", ["ros1-bz2", "ros2-mcap"])
def test_recordings_rosbags_wrote_give_the_walk_and_its_images(
    container: str, tmp_path: Path
) -> None:
    """A ROS 1 bag of bz2 chunks, and a ROS 2 bag in MCAP storage: every frame is the walk at
    its time, every keyframe the camera on it at its image's stamp with that image's pixels."""
    src = tmp_path / ("walk.bag" if container == "ros1-bz2" else "walk")
    _write_with_rosbags(src, container)
    if container == "ros1-bz2":
        assert b"compression=bz2" in src.read_bytes()
    else:
        assert "storage_identifier: mcap" in (src / "metadata.yaml").read_text()
        assert list(src.glob("*.mcap")) and not list(src.glob("*.db3"))
    report = ingest([src], tmp_path / "ds")
    assert report.ok, report.summary()
    rec = report.recordings[0]
    assert not [w for w in rec.warnings if "corrupt" in w or "decoded" in w], rec.warnings
    f = load_frames(tmp_path / "ds")
    assert f["t_ns"][0] == T0 and np.all(np.diff(f["t_ns"]) == 50_000_000)
    assert len(f["t_ns"]) == 61  # 3 s at 20 Hz
    t_s = (f["t_ns"] - T0) / 1e9
    pos, rot = _body(t_s)
    np.testing.assert_allclose(f["position_m"], pos, atol=2e-5)  # sin interpolated at 50 Hz
    assert (Rotation.from_quat(f["orientation_xyzw"]) * rot.inv()).magnitude().max() < 1e-9
    k = load_keyframes(tmp_path / "ds", images=True)
    assert len(k["t_ns"]) >= 3 and np.all(k["fx"] == 30.0) and np.all(k["width"] == 32)
    for i in range(len(k["t_ns"])):
        n, rest = divmod(int(k["image_t_ns"][i]) - T0, 200_000_000)
        assert rest == 0  # an image's own stamp
        p, r = _body(n * 0.2)
        t_wb = np.eye(4)
        t_wb[:3, :3], t_wb[:3, 3] = r.as_matrix(), p
        np.testing.assert_allclose(k["T_world_camera"][i], t_wb @ T_BODY_CAMERA, atol=1e-6)
        rgb, depth_mm = _frame_images(n)
        got = decode_color_jpeg(k["color_jpeg"][i]).astype(int)
        assert np.abs(got - rgb.astype(int)).max() <= 3
        np.testing.assert_array_equal(
            decode_depth_png(k["depth_png_mm"][i]), depth_mm.astype(np.float32) / 1000
        )


def _tum_folder(folder: Path) -> dict[str, Any]:
    """A TUM RGB-D folder as the benchmark ships it: rgb.txt and depth.txt (`# ` headers,
    `stamp path` lines), 640x480 PNGs (depth 16-bit, 5000 units a metre), groundtruth.txt of
    camera poses (optical frame, `t tx ty tz qx qy qz qw`) at 100 Hz on a clock of its own.
    The camera walks 0.8 m/s along the world's +x, looking along it, and turns slowly left.
    Depth images lie 10 ms after their colour image, as TUM's unsynchronised streams do."""
    import cv2

    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    t0 = 1305031102.0
    r_w_c0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # looking along +x

    def cam(t: np.ndarray) -> tuple[np.ndarray, Rotation]:
        d = np.asarray(t, np.float64) - t0
        pos = np.stack([0.8 * d, 0.1 * d, np.full_like(d, 1.5)], axis=-1)
        yaw = Rotation.from_rotvec(np.stack([0 * d, 0 * d, 0.15 * d], axis=-1))
        return pos, yaw * Rotation.from_matrix(r_w_c0)

    gt_t = t0 - 0.5 + np.arange(0, 500) / 100  # from before the first image to after the last
    pos, rot = cam(gt_t)
    rows = [f"{t:.4f} " + " ".join(f"{v:.9f}" for v in (*p, *q)) for t, p, q in
            zip(gt_t, pos, rot.as_quat(), strict=True)]  # fmt: skip
    (folder / "groundtruth.txt").write_text(
        "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n" + "\n".join(rows) + "\n"
    )
    rgb_lines, depth_lines = (
        ["# color images", "# file: 'x.bag'", "# timestamp filename"],
        ["# depth maps", "# file: 'x.bag'", "# timestamp filename"],
    )
    frames = []
    for i in range(13):  # 3 s at 4 Hz
        t_rgb, t_depth = t0 + i * 0.25, t0 + i * 0.25 + 0.01
        rgb = np.zeros((480, 640, 3), np.uint8)
        rgb[:] = (200, 20 + 10 * i, 90)  # RGB
        depth = np.full((480, 640), 5000 * 2 + 500 * i, np.uint16)  # 2 m + 0.1 m a frame
        cv2.imwrite(str(folder / f"rgb/{t_rgb:.6f}.png"), rgb[:, :, ::-1])
        cv2.imwrite(str(folder / f"depth/{t_depth:.6f}.png"), depth)
        rgb_lines.append(f"{t_rgb:.6f} rgb/{t_rgb:.6f}.png")
        depth_lines.append(f"{t_depth:.6f} depth/{t_depth:.6f}.png")
        frames.append((t_rgb, t_depth, rgb, depth))
    (folder / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (folder / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    return {"cam": cam, "frames": frames}


def test_tum_rgbd_folder_poses_images_and_units(tmp_path: Path) -> None:
    """A TUM RGB-D folder: the frames follow the ground truth, each keyframe's T_world_camera
    is the ground-truth camera pose at its depth image's stamp, its depth the PNG / 5000 (not
    the millimetres of other folders), its colour the PNG's (RGB, not BGR), its intrinsics
    TUM's default or the config's."""
    from egonav_data import IngestConfig

    folder = tmp_path / "rgbd_dataset_freiburg1_walk"
    truth = _tum_folder(folder)
    report = ingest([folder], tmp_path / "ds")
    assert report.ok, report.summary()
    rec = report.recordings[0]
    assert rec.unpaired_depth == 0 and rec.keyframes >= 2
    assert any("intrinsics" in w for w in rec.warnings)  # TUM ships none: the default is named
    f = load_frames(tmp_path / "ds")
    k = load_keyframes(tmp_path / "ds", images=True)
    # the body carries the camera looking ahead: body at the camera, x along its view
    t_s = f["t_ns"] / 1e9
    cam_pos, cam_rot = truth["cam"](t_s)
    np.testing.assert_allclose(f["position_m"], cam_pos, atol=1e-6)
    forward = Rotation.from_quat(f["orientation_xyzw"]).apply([1.0, 0.0, 0.0])
    np.testing.assert_allclose(forward, cam_rot.apply([0.0, 0.0, 1.0]), atol=1e-6)
    stamps = {round(td * 1e9): (rgb, depth) for _tr, td, rgb, depth in truth["frames"]}
    for i in range(len(k["t_ns"])):
        t_img = int(k["image_t_ns"][i])
        assert t_img in stamps  # the depth image's own stamp
        p, r = truth["cam"](t_img / 1e9)
        want = np.eye(4)
        want[:3, :3], want[:3, 3] = r.as_matrix(), p
        np.testing.assert_allclose(k["T_world_camera"][i], want, atol=1e-6)
        rgb, depth = stamps[t_img]
        got = decode_color_jpeg(k["color_jpeg"][i]).astype(int)
        assert np.abs(got - rgb.astype(int)).max() <= 3
        np.testing.assert_allclose(decode_depth_png(k["depth_png_mm"][i]), depth / 5000, atol=5e-4)
    assert np.all(k["fx"] == 525.0) and np.all(k["cx"] == 319.5) and np.all(k["width"] == 640)
    cfg = IngestConfig(intrinsics=(517.3, 516.5, 318.6, 255.3))  # fr1's calibration
    assert ingest([folder], tmp_path / "ds2", cfg).ok
    k2 = load_keyframes(tmp_path / "ds2")
    assert np.all(k2["fx"] == 517.3) and np.all(k2["cy"] == 255.3) and np.all(k2["height"] == 480)
