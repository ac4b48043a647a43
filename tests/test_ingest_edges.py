"""Edge cases of real-world recordings: gaps at keyframes, several joint publishers, empty
topics, no camera_info, summaries without schemas, two files of the same name."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mcap.writer import Writer as McapWriter

from egonav_data import Dataset, IngestConfig, ingest, load_frames, load_keyframes
from egonav_data.recording.writers import Messages, RecordingWriter

from .rigs import IDENT, T0, add_odom, camera_rig


def _rig(
    path: Path,
    pose_times_s: list[float],
    x_of_t,
    image_times_s: list[float],
    info: bool = True,
    extra=None,
) -> Path:
    with camera_rig(path) as w:
        m = w.msgs
        events = [(t, "pose") for t in pose_times_s] + [(t, "img") for t in image_times_s]
        for t_s, kind in sorted(events):
            t = T0 + round(t_s * 1e9)
            if kind == "pose":
                add_odom(w, t, np.array([x_of_t(t_s), 0, 1.2]))
            else:
                if info:
                    w.add(
                        "/camera/color/camera_info",
                        "sensor_msgs/msg/CameraInfo",
                        t,
                        m.camera_info(t, "cam", 32, 24, 30.0, 30.0, 16.0, 12.0),
                    )
                w.add(
                    "/camera/color/image_raw",
                    "sensor_msgs/msg/Image",
                    t,
                    m.image(t, "cam", np.full((24, 32, 3), 90, np.uint8), "rgb8"),
                )
                w.add(
                    "/camera/depth/image_rect_raw",
                    "sensor_msgs/msg/Image",
                    t,
                    m.image(t, "cam", np.full((24, 32), 2000, np.uint16), "16UC1"),
                )
            if extra is not None:
                extra(w, t_s, t, kind)
    return path


def test_keyframe_pose_is_never_interpolated_across_a_gap(tmp_path: Path) -> None:
    # poses 0-1 s and 2-3 s; the tracker relocalised 10 m away during the pause
    poses = [i / 100 for i in range(0, 101)] + [2 + i / 100 for i in range(0, 101)]
    imgs = [i / 10 for i in range(0, 31)] + [1.97]
    path = _rig(tmp_path / "gap.mcap", poses, lambda t: t if t <= 1.0 else 10.0 + t, imgs)
    r = ingest([path], tmp_path / "ds").recordings[0]
    assert r.status == "done" and r.segments == 2, r.reason
    f = load_frames(tmp_path / "ds")
    k = load_keyframes(tmp_path / "ds")
    for i, fi in enumerate(k["frame_index"]):
        # the camera sits where the body is in that segment (x of the body: the camera's z)
        seg_x = f["position_m"][f["segment_id"] == f["segment_id"][fi], 0]
        cam_x = k["T_world_camera"][i][0, 3]
        assert seg_x.min() - 0.06 <= cam_x <= seg_x.max() + 0.06


def test_joint_states_from_two_publishers_are_kept_apart_by_name(tmp_path: Path) -> None:
    def joints(w: RecordingWriter, t_s: float, t: int, kind: str) -> None:
        if kind == "pose":
            names, pos = (
                (["hip_l", "knee_l"], [0.1, 0.2])
                if round(t_s * 100) % 2
                else (["hip_r", "knee_r"], [-0.5, 1.5])
            )
            w.add(
                "/joint_states",
                "sensor_msgs/msg/JointState",
                t,
                w.msgs.joint_state(t, names, np.array(pos)),
            )

    path = _rig(
        tmp_path / "j.mcap",
        [i / 100 for i in range(200)],
        lambda t: t,
        [i / 10 for i in range(20)],
        extra=joints,
    )
    ingest([path], tmp_path / "ds")
    f = load_frames(tmp_path / "ds")
    marker = Dataset.open(tmp_path / "ds").marker("j")
    assert marker is not None
    names = marker["joint_names"]
    assert sorted(names) == ["hip_l", "hip_r", "knee_l", "knee_r"]
    j = f["joint_positions_rad"]
    np.testing.assert_allclose(j[:, names.index("hip_l")], 0.1)
    np.testing.assert_allclose(j[:, names.index("knee_r")], 1.5)


def test_no_camera_info_with_configured_intrinsics_keeps_the_image_size(tmp_path: Path) -> None:
    path = _rig(
        tmp_path / "noinfo.mcap",
        [i / 100 for i in range(200)],
        lambda t: t,
        [i / 10 for i in range(20)],
        info=False,
    )
    cfg = IngestConfig(intrinsics=(30.0, 30.0, 16.0, 12.0))
    r = ingest([path], tmp_path / "ds", cfg).recordings[0]
    assert r.status == "done", r.reason
    k = load_keyframes(tmp_path / "ds")
    assert np.all(k["width"] == 32) and np.all(k["height"] == 24) and np.all(k["fx"] == 30.0)


def test_an_empty_topic_plays_no_role(tmp_path: Path) -> None:
    path = tmp_path / "empty.mcap"
    m = Messages(ros1=False)
    with path.open("wb") as fh:
        w = McapWriter(fh)
        w.start()
        sid = w.register_schema(
            "nav_msgs/msg/Odometry", "ros2msg", m.definition("nav_msgs/msg/Odometry").encode()
        )
        w.register_channel("/odom", "cdr", sid)  # declared, never written
        sid2 = w.register_schema(
            "geometry_msgs/msg/PoseStamped",
            "ros2msg",
            m.definition("geometry_msgs/msg/PoseStamped").encode(),
        )
        ch = w.register_channel("/vrpn/pose", "cdr", sid2)
        for i in range(200):
            t = T0 + i * 10_000_000
            w.add_message(
                ch,
                t,
                m.serialize(
                    m.pose_stamped(t, "map", np.array([i / 100, 0, 0]), IDENT),
                    "geometry_msgs/msg/PoseStamped",
                ),
                t,
            )
        w.finish()
    r = ingest([path], tmp_path / "ds", IngestConfig(pose_only=True)).recordings[0]
    assert r.status == "done", r.reason
    assert Dataset.open(tmp_path / "ds").marker("empty")["roles"]["pose"] == "/vrpn/pose"


def test_summary_without_schemas_is_read_by_a_scan(tmp_path: Path) -> None:
    path = tmp_path / "noschemas.mcap"
    m = Messages(ros1=False)
    with path.open("wb") as fh:
        w = McapWriter(fh, repeat_schemas=False)
        w.start()
        sid = w.register_schema(
            "nav_msgs/msg/Odometry", "ros2msg", m.definition("nav_msgs/msg/Odometry").encode()
        )
        ch = w.register_channel("/odom", "cdr", sid)
        for i in range(100):
            t = T0 + i * 10_000_000
            w.add_message(
                ch,
                t,
                m.serialize(
                    m.odometry(
                        t, "odom", "base_link", np.zeros(3), IDENT, np.zeros(3), np.zeros(3)
                    ),
                    "nav_msgs/msg/Odometry",
                ),
                t,
            )
        w.finish()
    r = ingest([path], tmp_path / "ds", IngestConfig(pose_only=True)).recordings[0]
    assert r.status == "done" and r.frames == 20, r.reason


def test_a_file_of_the_same_name_from_elsewhere_does_not_replace_silently(
    tiny_mcap: Path, tmp_path: Path
) -> None:
    other = tmp_path / "elsewhere" / tiny_mcap.name
    other.parent.mkdir()
    _rig(other, [i / 100 for i in range(150)], lambda t: t, [i / 10 for i in range(15)])
    assert ingest([tiny_mcap], tmp_path / "ds").ok
    r = ingest([other], tmp_path / "ds").recordings[0]
    assert r.status == "failed" and "already holds" in r.reason and "--force" in r.reason
    assert ingest([other], tmp_path / "ds", force=True).ok


def _noise_rgb(t_s: float) -> np.ndarray:
    """A 64x48 colour image of noise, the same for the same time (incompressible: its pixels
    lie in the MCAP chunk as they are, where a flipped byte is found)."""
    rng = np.random.default_rng(round(t_s * 1000))
    return rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)


def _textured_rig(path: Path, seconds: float) -> Path:
    """Walking 1 m/s along x for `seconds`: odometry at 100 Hz, 64x48 noise colour and flat
    depth at 10 Hz, written by our writer (one 1 MiB chunk)."""
    with camera_rig(path) as w:
        m = w.msgs
        for i in range(round(seconds * 100)):
            t_s = i / 100
            t = T0 + round(t_s * 1e9)
            add_odom(w, t, np.array([t_s, 0, 1.2]))
            if i % 10:
                continue
            w.add(
                "/camera/color/camera_info",
                "sensor_msgs/msg/CameraInfo",
                t,
                m.camera_info(t, "cam", 64, 48, 60.0, 60.0, 32.0, 24.0),
            )
            w.add("/camera/color/image_raw", "sensor_msgs/msg/Image", t,
                  m.image(t, "cam", _noise_rgb(t_s), "rgb8"))  # fmt: skip
            w.add("/camera/depth/image_rect_raw", "sensor_msgs/msg/Image", t,
                  m.image(t, "cam", np.full((48, 64), 2000, np.uint16), "16UC1"))  # fmt: skip
    return path


def _rechunk(src: Path, dst: Path, chunk_size: int) -> None:
    """`src`'s messages rewritten by the mcap library's writer in small zstd chunks."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType

    with src.open("rb") as fi, dst.open("wb") as fo:
        w = McapWriter(fo, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="test")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in make_reader(fi).iter_messages():
            assert schema is not None
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding, schemas[channel.schema_id]
                )
            w.add_message(
                channels[channel.id], message.log_time, message.data, message.publish_time
            )
        w.finish()


def test_damaged_keyframe_chunk_leaves_only_its_keyframes_out(tmp_path: Path) -> None:
    """Images spread over many small chunks; one byte of the pixels of the second keyframe's
    colour image is flipped. The first pass reads only image headers and never notices; the
    second finds that chunk's CRC wrong. Exactly the keyframes whose images lie in that chunk
    are left out; every other keyframe is written as from the sound file, and the frames are
    the same but for those keyframes' flags."""
    from egonav_data.recording.mcap import McapRecording

    path = tmp_path / "d.mcap"
    _rechunk(_textured_rig(tmp_path / "src.mcap", 4.0), path, chunk_size=24_000)
    clean = ingest([path], tmp_path / "clean").recordings[0]
    assert clean.status == "done" and clean.keyframes == 4, clean.reason
    k = load_keyframes(tmp_path / "clean", images=True)
    image_topics = ["/camera/color/image_raw", "/camera/depth/image_rect_raw"]
    with McapRecording(path) as rec:
        chunk_of = {(m.topic, m.log_time_ns): m.locator[0] for m in rec.messages(image_topics)}
    assert len(set(chunk_of.values())) > 10  # the images lie in many chunks
    kf_chunks = [{chunk_of[(tp, int(t))] for tp in image_topics} for t in k["image_t_ns"]]
    damaged = chunk_of[(image_topics[0], int(k["image_t_ns"][1]))]
    lost = [i for i, chunks in enumerate(kf_chunks) if damaged in chunks]
    assert lost == [1]
    # flip a byte of that colour image's pixels, where they lie in the file
    data = bytearray(path.read_bytes())
    pixels = _noise_rgb((int(k["image_t_ns"][1]) - T0) / 1e9).tobytes()
    at = data.find(pixels[1000:1032])
    assert at > damaged and data.find(pixels[1000:1032], at + 1) == -1
    data[at + 10] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))

    r = ingest([bad], tmp_path / "ds").recordings[0]
    assert r.status == "done", r.reason
    assert any("corrupt" in w for w in r.warnings)
    assert any("1 keyframe(s) left out" in w for w in r.warnings), r.warnings
    assert r.keyframes == clean.keyframes - len(lost)
    kk = load_keyframes(tmp_path / "ds", images=True)
    keep = [i for i in range(len(k["frame_index"])) if i not in lost]
    assert kk["frame_index"].tolist() == [int(k["frame_index"][i]) for i in keep]
    assert kk["keyframe_index"].tolist() == list(range(len(keep)))
    np.testing.assert_array_equal(kk["image_t_ns"], k["image_t_ns"][keep])
    np.testing.assert_array_equal(kk["T_world_camera"], k["T_world_camera"][keep])
    for col in ("color_jpeg", "depth_png_mm"):
        assert list(kk[col]) == [k[col][i] for i in keep], col
    f, fc = load_frames(tmp_path / "ds"), load_frames(tmp_path / "clean")
    np.testing.assert_array_equal(f["position_m"], fc["position_m"])
    assert np.flatnonzero(f["is_keyframe"]).tolist() == kk["frame_index"].tolist()
    assert f["keyframe_index"].tolist() == (np.cumsum(f["is_keyframe"]) - 1).tolist()
    assert fc["keyframe_index"].tolist() == (np.cumsum(fc["is_keyframe"]) - 1).tolist()
