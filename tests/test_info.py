"""egonav-info: what a recording holds and what ingest would make of it; what a dataset holds."""

from __future__ import annotations

import json
import shutil
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from egonav_cli.info import main as info_main
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from egonav_data import Dataset, IngestConfig, ingest
from egonav_data.classes import CLASS_COLORS, CLASS_NAMES
from egonav_data.pipeline.info import (
    InputError,
    dataset_info,
    describe,
    fill_share,
    recording_info,
)
from egonav_data.pipeline.preview import TRAJECTORY_SIZE_PX, plot_trajectories, top_view_figure
from egonav_data.recording.writers import Messages
from egonav_data.stages.pointcloud import PointCloud
from egonav_data.store.reads import DatasetReader

from .conftest import copy_dataset, real, snapshot
from .rigs import IDENT, OPT, T0

S = 1_000_000_000
DEPTH = "/camera/depth/image_rect_raw"
INFO = "/camera/depth/camera_info"


def _write_walk(
    path: Path,
    pieces: list[tuple[float, float, tuple[float, float, float], tuple[float, float, float]]],
    pose_hz: float = 50.0,
    depth_hz: float | None = None,
) -> None:
    """An MCAP written with the mcap library (uncompressed 4 kB chunks, unlike our writer's
    1 MB zstd ones): /odom at pose_hz over each piece (start s, end s, start position,
    velocity m/s), /tf_static, and 8x6 depth images with their camera_info at depth_hz."""
    m = Messages(ros1=False)
    with path.open("wb") as fh:
        w = McapWriter(fh, chunk_size=4096, compression=CompressionType.NONE)
        w.start(profile="ros2", library="test")
        chans: dict[str, int] = {}

        def add(topic: str, msgtype: str, t: int, msg: object) -> None:
            if topic not in chans:
                sid = w.register_schema(msgtype, "ros2msg", m.definition(msgtype).encode())
                chans[topic] = w.register_channel(topic, "cdr", sid)
            w.add_message(chans[topic], t, m.serialize(msg, msgtype), t)

        tf_static = m.tf(T0, [("base_link", "cam", np.zeros(3), OPT)])
        add("/tf_static", "tf2_msgs/msg/TFMessage", T0, tf_static)
        for start_s, end_s, p0, v in pieces:
            n = round((end_s - start_s) * pose_hz)
            for i in range(n + 1):
                dt = i / pose_hz
                t = T0 + round((start_s + dt) * S)
                p = np.asarray(p0) + dt * np.asarray(v)
                odom = m.odometry(t, "odom", "base_link", p, IDENT, np.asarray(v), np.zeros(3))
                add("/odom", "nav_msgs/msg/Odometry", t, odom)
        if depth_hz:
            end = max(piece[1] for piece in pieces)
            for i in range(round(end * depth_hz) + 1):
                t = T0 + round(i / depth_hz * S)
                depth = np.full((6, 8), 1500, np.uint16)
                add(DEPTH, "sensor_msgs/msg/Image", t, m.image(t, "cam", depth, "16UC1"))
                info = m.camera_info(t, "cam", 8, 6, 5.0, 5.0, 4.0, 3.0)
                add(INFO, "sensor_msgs/msg/CameraInfo", t, info)
        w.finish()


LINE = [(0.0, 5.0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0))]
"""5 s at 1 m/s along x."""
GAP = [(0.0, 2.0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)), (3.0, 5.0, (10.0, 5.0, 0.0), (0.0, 1.0, 0.0))]
"""2 m along x, a 1 s pause in the poses over which the body jumps from (2, 0) to (10, 5),
then 2 m along y."""


@pytest.fixture(scope="module")
def pose_only_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two pose-only recordings of known paths (line: train, gap: test). Read-only."""
    folder = tmp_path_factory.mktemp("poses")
    cfg = IngestConfig(pose_only=True)
    for name, pieces, split in (("line", LINE, "train"), ("gap", GAP, "test")):
        _write_walk(folder / f"{name}.mcap", pieces)
        report = ingest([folder / f"{name}.mcap"], folder / "ds", cfg, split=split)
        assert report.ok, report.summary()
    return folder / "ds"


# --------------------------------------------------------------------------- recordings
def test_counts_rates_and_duration_of_a_recording_of_known_rates(tmp_path: Path) -> None:
    """Rates are (count - 1) / span (count / span would read 50.25 Hz here), the duration is
    first to last message, and each topic carries the role ingest gives it."""
    path = tmp_path / "walk.mcap"
    _write_walk(path, [(0.0, 4.0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0))], depth_hz=10.0)
    info = recording_info(path)
    by = {t.name: t for t in info.topics}
    assert {n: t.count for n, t in by.items()} == {
        "/tf_static": 1,
        "/odom": 201,
        DEPTH: 41,
        INFO: 41,
    }
    assert by["/odom"].rate_hz == pytest.approx(50.0, abs=1e-9)
    assert by[DEPTH].rate_hz == pytest.approx(10.0, abs=1e-9)
    assert by["/tf_static"].rate_hz is None
    assert info.duration_s == pytest.approx(4.0, abs=1e-9)
    assert info.messages == 284 and info.format == "mcap"
    assert by["/odom"].roles == ("pose",)
    assert by[DEPTH].roles == ("depth",) and by[INFO].roles == ("depth_info",)
    assert by["/tf_static"].roles == ("tf_static",)
    assert info.roles_error is None
    # without the pass: the index's counts, no times
    quick = recording_info(path, scan=False)
    assert {t.name: t.count for t in quick.topics} == {n: t.count for n, t in by.items()}
    assert all(t.rate_hz is None for t in quick.topics) and quick.duration_s is None


def test_the_dry_run_chooses_what_ingest_records(tiny_mcap: Path, tmp_path: Path) -> None:
    """The synthetic rig (colour, depth, labels, camera infos, tf) under realsense-ros names:
    the roles the dry run reports are the ones ingest writes into the marker."""
    info = recording_info(tiny_mcap)
    assert info.roles is not None and info.roles_error is None
    report = ingest([tiny_mcap], tmp_path / "ds")
    assert report.ok, report.summary()
    recorded = Dataset.open(tmp_path / "ds").marker(tiny_mcap.stem)["roles"]
    dry = info.roles
    assert recorded == {
        k: v
        for k, v in {
            "pose": ",".join(dry.pose_tracks),
            "color": dry.color,
            "depth": dry.depth,
            "semantic": dry.semantic,
            "joints": dry.joints,
        }.items()
        if v
    }
    assert dry.semantic is not None and dry.color is not None  # the rich case, not pose alone


def test_the_dry_run_writes_nothing(
    tiny_mcap: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """egonav-info on a recording, in text and JSON: the recording's folder and the working
    folder hold the same files, byte for byte, before and after."""
    src = tmp_path / "rec"
    src.mkdir()
    shutil.copy(tiny_mcap, src / tiny_mcap.name)
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    before = snapshot(tmp_path)
    for args in ([str(src / tiny_mcap.name)], [str(src / tiny_mcap.name), "--json"], [str(src)]):
        result = CliRunner().invoke(info_main, args)
        assert result.exit_code == 0, result.output
    assert snapshot(tmp_path) == before


def _mcap_times(path: Path) -> dict[str, list[int]]:
    from mcap.reader import make_reader

    times: dict[str, list[int]] = defaultdict(list)
    with path.open("rb") as fh:
        for _schema, channel, message in make_reader(fh).iter_messages():
            times[channel.topic].append(message.log_time)
    return times


def test_real_ros2_mcap_counts_and_rates_match_the_mcap_library() -> None:
    path = real("evo_pose_bags", "nav2_turtlebot.mcap")
    info = recording_info(path)
    by = {t.name: t for t in info.topics}
    assert {n: t.count for n, t in by.items()} == {
        "/odom": 2639,
        "/tf": 5422,
        "/tf_static": 1,
        "/amcl_pose": 135,
    }
    for topic, times in _mcap_times(path).items():
        span_s = (max(times) - min(times)) / 1e9
        if len(times) > 1:
            assert by[topic].rate_hz == pytest.approx((len(times) - 1) / span_s, rel=1e-12)
        assert (by[topic].first_ns, by[topic].last_ns) == (min(times), max(times))
    assert 96.0 < (info.duration_s or 0) < 98.0
    assert by["/odom"].roles == ("pose",) and by["/tf"].roles == ("tf",)
    assert info.roles_error is not None and "--pose-only" in info.roles_error
    ok = recording_info(path, IngestConfig(pose_only=True))
    assert ok.roles_error is None and ok.roles is not None
    assert ok.roles.pose_tracks == ("/odom",)


def test_real_ros1_bag_an_ambiguous_pose_is_reported_and_a_mapping_settles_it() -> None:
    from rosbags.highlevel import AnyReader

    path = real("evo_pose_bags", "ROS_example.bag")
    info = recording_info(path)
    counts = {t.name: t.count for t in info.topics}
    assert counts == {"groundtruth": 12765, "ORB-SLAM": 8362, "S-PTAM": 5439}
    times: dict[str, list[int]] = defaultdict(list)
    with AnyReader([path]) as reader:
        for conn, t_ns, _raw in reader.messages():
            times[conn.topic].append(t_ns)
    rates = {t.name: t.rate_hz for t in info.topics}
    for topic, ts in times.items():
        assert rates[topic] == pytest.approx((len(ts) - 1) / ((max(ts) - min(ts)) / 1e9))
    assert 888.0 < (info.duration_s or 0) < 890.0
    assert info.roles is None
    assert info.roles_error is not None
    assert "3 geometry_msgs/msg/PoseStamped topics" in info.roles_error
    assert "--topic pose=TOPIC" in info.roles_error
    mapped = recording_info(
        path, IngestConfig(pose_only=True, topics={"pose": "groundtruth"}), scan=False
    )
    assert mapped.roles is not None and mapped.roles.pose_tracks == ("groundtruth",)
    assert mapped.roles_error is None
    assert {t.name: t.roles for t in mapped.topics}["groundtruth"] == ("pose",)


def test_real_rs_record_bag_a_still_camera_dry_run() -> None:
    path = real("realsense_d435_single", "single_depth_color_640x480.bag")
    info = recording_info(path)
    assert info.messages == 135
    assert info.duration_s is not None and 0.15 < info.duration_s < 0.19
    assert info.roles_error is not None and "--static-pose" in info.roles_error
    still = recording_info(path, IngestConfig(static_pose=True))
    assert still.roles_error is None and still.static_pose
    by = {t.name: t.roles for t in still.topics if t.roles}
    assert by == {
        "/device_0/sensor_0/Depth_0/image/data": ("depth",),
        "/device_0/sensor_1/Color_0/image/data": ("color",),
        "/device_0/sensor_0/Depth_0/info/camera_info": ("depth_info",),
        "/device_0/sensor_1/Color_0/info/camera_info": ("color_info",),
        "/device_0/sensor_0/option/Depth Units/value": ("depth_units",),
        "/device_0/sensor_0/Depth_0/tf/0": ("extrinsic",),
        "/device_0/sensor_1/Color_0/tf/0": ("extrinsic",),
    }


def test_real_track_file_is_pose_only_as_ingest_takes_it() -> None:
    """ETH/UCY annotations every 0.4 s, a topic a person: the dry run sets pose_only for a
    format without images (ingest does; without it the depth role would be missing)."""
    info = recording_info(real("ethucy", "eth", "test", "biwi_eth.txt"))
    assert info.pose_only and info.roles_error is None and info.roles is not None
    assert len(info.roles.pose_tracks) == len(info.topics) == 360
    rates = [t.rate_hz for t in info.topics if (t.count or 0) > 1]
    assert len(rates) > 300 and np.allclose(rates, 2.5, atol=1e-9)


def test_a_folder_of_recordings_is_each_described(tmp_path: Path) -> None:
    _write_walk(tmp_path / "a.mcap", LINE)
    (tmp_path / "sub").mkdir()
    _write_walk(tmp_path / "sub" / "b.mcap", GAP)
    (tmp_path / "notes.md").write_text("not a recording\n")
    info = describe(tmp_path)
    assert [Path(r.path).name for r in info.recordings] == ["a.mcap", "b.mcap"]
    assert [sum(t.count or 0 for t in r.topics) for r in info.recordings] == [252, 203]
    assert info.as_dict()["kind"] == "recordings" and not info.problems


# --------------------------------------------------------------------------- datasets
def test_dataset_of_known_paths_duration_distance_speed_and_split(pose_only_dataset: Path) -> None:
    """The gap's 9.4 m jump is no distance walked (a sum over every frame would say 13.4 m),
    and the speeds are those within segments."""
    info = dataset_info(pose_only_dataset)
    by = {r.recording_id: r for r in info.recordings}
    assert sorted(by) == ["gap", "line"]
    line, gap = by["line"], by["gap"]
    assert (line.split, gap.split) == ("train", "test")
    assert line.frames == 101 and line.segments == 1
    assert line.duration_s == pytest.approx(5.0, abs=1e-9)
    assert line.distance_m == pytest.approx(5.0, abs=1e-6)
    assert line.median_speed_mps == pytest.approx(1.0, abs=1e-6)
    assert gap.segments == 2 and gap.frames == 82
    assert gap.duration_s == pytest.approx(5.0, abs=1e-9)
    assert gap.distance_m == pytest.approx(4.0, abs=1e-6)
    assert gap.median_speed_mps == pytest.approx(1.0, abs=1e-6)
    for r in (line, gap):
        assert (r.keyframes, r.panoramas, r.fill_share, r.vm_status) == (0, 0, None, "none")
        assert r.config_hash == IngestConfig(pose_only=True).hash()
        assert r.ingest_config == IngestConfig(pose_only=True).to_dict()
        assert r.vm_config is None and r.source_format == "mcap"
        marker = Dataset.open(pose_only_dataset).marker(r.recording_id)
        assert list(r.warnings) == marker["warnings"]
    totals = info.totals()
    assert totals["splits"] == {"train": 1, "test": 1}
    assert totals["distance_m"] == pytest.approx(9.0, abs=1e-5)
    text = info.summary()
    assert f"ingest config {line.config_hash}: pose_only=True; defaults otherwise" in text
    assert "no visual memory: gap, line" in text


def _fill_by_pyarrow(ds: Path, rid: str) -> tuple[float, int]:
    """Share of panorama pixels with depth (D < 255), read with pyarrow alone."""
    table = pq.read_table(ds / "vm" / f"recording_id={rid}" / "part-0.parquet")
    filled = 0
    for blob in table.column("panorama").to_pylist():
        d = np.frombuffer(blob, np.uint8).reshape(5, 180, 360)[3]
        filled += int(np.count_nonzero(d != 255))
    return filled / (table.num_rows * 180 * 360), table.num_rows


def test_dataset_with_panoramas_counts_keyframes_panoramas_and_fill(built_dataset: Path) -> None:
    info = dataset_info(built_dataset)
    assert [r.recording_id for r in info.recordings] == ["rec_0001", "walk"]
    reader = DatasetReader(built_dataset)
    for r in info.recordings:
        share, rows = _fill_by_pyarrow(built_dataset, r.recording_id)
        kf = pq.read_metadata(
            built_dataset / "keyframes" / f"recording_id={r.recording_id}" / "part-0.parquet"
        ).num_rows
        assert (r.panoramas, r.keyframes, r.vm_status) == (rows, kf, "ok")
        assert r.panoramas == r.frames and r.keyframes > 1
        assert r.fill_share == pytest.approx(share, abs=1e-4) and r.fill_from == "marker"
        assert 0.0 < share < 1.0
        # counted from the pixels: the same share as the build counted
        assert fill_share(reader, r.recording_id) == pytest.approx(share, abs=1e-12)
        assert r.vm_config is not None and r.vm_config["segmenter"] == "groundtruth"
        assert 5.9 < r.duration_s < 6.1 and r.distance_m > 3.0
    assert {r.recording_id: r.split for r in info.recordings} == {
        "walk": "train",
        "rec_0001": "test",
    }
    assert info.vm_built_with is not None and info.vm_built_with["segmenter"] == "groundtruth"


def test_fill_is_counted_where_the_marker_lacks_it_and_stale_panoramas_are_named(
    built_dataset: Path, tmp_path: Path
) -> None:
    ds = copy_dataset(built_dataset, tmp_path / "ds")
    share, _ = _fill_by_pyarrow(ds, "walk")
    marker_path = Dataset.open(ds).marker_path("walk")
    marker = json.loads(marker_path.read_text())
    del marker["vm"]["filled_fraction"]
    marker_path.write_text(json.dumps(marker))
    # every pixel labelled "other", as a segmenter may: the depth decides the fill, not the class
    vm_path = ds / "vm" / "recording_id=walk" / "part-0.parquet"
    vm = pq.read_table(vm_path)
    panos = [
        np.frombuffer(b, np.uint8).reshape(5, 180, 360).copy() for b in vm["panorama"].to_pylist()
    ]
    for p in panos:
        p[4] = 7
    relabelled = vm.set_column(
        vm.schema.get_field_index("panorama"),
        vm.schema.field("panorama"),
        pa.array([p.tobytes() for p in panos], pa.binary()),
    )
    pq.write_table(relabelled, vm_path, row_group_size=16)
    # the other recording's frames change after its panoramas were built
    frames = ds / "frames" / "recording_id=rec_0001" / "part-0.parquet"
    table = pq.read_table(frames)
    pq.write_table(table.slice(0, table.num_rows - 1), frames)
    by = {r.recording_id: r for r in dataset_info(ds).recordings}
    assert by["walk"].fill_from == "panoramas"
    assert by["walk"].fill_share == pytest.approx(share, abs=1e-12) and share > 0
    assert by["walk"].vm_status == "ok"
    stale = by["rec_0001"]
    assert stale.vm_status == "invalid" and "egonav-build-vm" in (stale.vm_problem or "")
    assert "panoramas unusable" in dataset_info(ds).summary()


def test_an_unreadable_recording_is_reported_and_the_rest_kept(
    pose_only_dataset: Path, tmp_path: Path
) -> None:
    ds = copy_dataset(pose_only_dataset, tmp_path / "ds")
    shutil.rmtree(ds / "frames" / "recording_id=gap")
    info = dataset_info(ds)
    assert [r.recording_id for r in info.recordings] == ["line"]
    assert len(info.problems) == 1 and info.problems[0].startswith("gap: ")
    r = CliRunner().invoke(info_main, [str(ds)])
    assert r.exit_code == 1 and "line" in r.output and "gap: " in r.output


# --------------------------------------------------------------------------- pictures
def test_plot_of_a_pose_only_dataset(pose_only_dataset: Path, tmp_path: Path) -> None:
    import matplotlib.image

    out = tmp_path / "pics" / "trajectories.png"
    r = CliRunner().invoke(info_main, [str(pose_only_dataset), "--plot", str(out), "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["plot"] == str(out)
    img = matplotlib.image.imread(out)[:, :, :3]
    assert img.shape[:2] == (TRAJECTORY_SIZE_PX[1], TRAJECTORY_SIZE_PX[0])
    rgb = np.round(img * 255).astype(int).reshape(-1, 3)
    tab10 = {"C0": (31, 119, 180), "C1": (255, 127, 14)}  # one colour a recording
    for name, colour in tab10.items():
        assert (np.abs(rgb - colour).sum(axis=1) <= 60).sum() > 100, name
    assert [p.name for p in out.parent.iterdir()] == ["trajectories.png"]  # no temporaries


def test_plot_draws_each_recordings_path_from_above(
    pose_only_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The lines drawn are the frames' x and y (m, not x and z, nor against the frame
    index), one a recording, broken where a segment ends (the `gap` walk has two)."""
    import matplotlib.figure

    drawn: list[matplotlib.figure.Figure] = []
    save = matplotlib.figure.Figure.savefig

    def keep(self: matplotlib.figure.Figure, *args: object, **kwargs: object) -> None:
        drawn.append(self)
        save(self, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep)
    plot_trajectories(pose_only_dataset, tmp_path / "t.png")
    (fig,) = drawn
    lines = {ln.get_label(): ln for ln in fig.axes[0].get_lines()}
    reader = DatasetReader(pose_only_dataset)
    for rid in ("line", "gap"):
        f = reader.frames(rid)
        x, y = (np.asarray(v, float) for v in lines[rid].get_data())
        breaks = np.isnan(x)
        assert breaks.sum() == len(np.unique(f["segment_id"])) - 1
        np.testing.assert_allclose(x[~breaks], f["position_m"][:, 0])
        np.testing.assert_allclose(y[~breaks], f["position_m"][:, 1])
    assert np.ptp(reader.frames("gap")["position_m"][:, 1]) > 0.5  # a path that uses y


def test_plot_refuses_an_unknown_format_and_an_empty_dataset(
    pose_only_dataset: Path, tmp_path: Path
) -> None:
    from egonav_data.errors import ConfigError, DatasetError

    with pytest.raises(ConfigError, match=r"\.png"):
        plot_trajectories(pose_only_dataset, tmp_path / "t.xyz")
    assert not (tmp_path / "t.xyz").exists()
    empty = Dataset.create_or_open(tmp_path / "empty", IngestConfig().to_dict(), 20.0)
    with pytest.raises(DatasetError, match="no ingested recording"):
        plot_trajectories(empty, tmp_path / "t.png")


def test_top_view_legend_names_the_classes_it_shows_in_the_palette() -> None:
    import matplotlib.colors

    classes = np.array([3, 0, 5, 5, 0], np.uint8)
    cloud = PointCloud(
        np.random.default_rng(0).normal(size=(5, 3)), np.zeros((5, 3), np.uint8), classes
    )
    fig = top_view_figure(cloud, np.zeros((4, 3)), "t")
    legend = fig.axes[0].get_legend()
    labels = [t.get_text() for t in legend.get_texts()]
    assert labels == ["trajectory", "0 floor", "3 wall", "5 human"]
    for patch, cls in zip(legend.get_patches(), (0, 3, 5), strict=True):
        got = np.array(matplotlib.colors.to_rgb(patch.get_facecolor())) * 255
        assert np.allclose(got, CLASS_COLORS[cls], atol=0.5), CLASS_NAMES[cls]


# --------------------------------------------------------------------------- the command
def test_cli_json_of_a_recording_and_table_of_a_dataset(
    pose_only_dataset: Path, tmp_path: Path
) -> None:
    path = tmp_path / "walk.mcap"
    _write_walk(path, LINE)
    r = CliRunner().invoke(info_main, [str(path), "--json", "--pose-only"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.output)
    assert doc["kind"] == "recording" and doc["schema_version"] == 1
    odom = next(t for t in doc["topics"] if t["name"] == "/odom")
    assert (odom["count"], odom["rate_hz"], odom["roles"]) == (251, 50.0, ["pose"])
    assert doc["roles"]["pose_tracks"] == ["/odom"] and doc["roles_error"] is None
    assert doc["duration_s"] == 5.0 and doc["pose_only"] is True
    r = CliRunner().invoke(info_main, [str(pose_only_dataset)])
    assert r.exit_code == 0, r.output
    header = next(line for line in r.output.splitlines() if line.startswith("recording "))
    assert header.split() == [
        "recording",
        "split",
        "duration_s",
        "distance_m",
        "median_mps",
        "frames",
        "segments",
        "keyframes",
        "panoramas",
        "fill",
    ]
    row = next(line for line in r.output.splitlines() if line.startswith("gap "))
    assert row.split() == ["gap", "test", "5.00", "4.00", "1.00", "82", "2", "0", "0", "-"]
    doc = json.loads(CliRunner().invoke(info_main, [str(pose_only_dataset), "--json"]).output)
    assert doc["kind"] == "dataset" and doc["totals"]["recordings"] == 2


def test_cli_bad_input_exits_2_in_one_line(pose_only_dataset: Path, tmp_path: Path) -> None:
    (tmp_path / "notes.md").write_text("hello\n")
    (tmp_path / "empty").mkdir()
    runner = CliRunner()
    for bad in (tmp_path / "notes.md", tmp_path / "empty", tmp_path / "missing.bag"):
        r = runner.invoke(info_main, [str(bad)])
        assert r.exit_code == 2, r.output
        lines = r.output.strip().splitlines()
        assert len(lines) == 1 and str(bad) in lines[0]
        assert "expected a recording, a folder of recordings or an EgoNav dataset" in lines[0]
    with pytest.raises(InputError):
        describe(tmp_path / "empty")
    rec = tmp_path / "walk.mcap"
    _write_walk(rec, LINE)
    r = runner.invoke(info_main, [str(rec), "--plot", str(tmp_path / "t.png")])
    assert r.exit_code == 2 and "not a dataset" in r.output
    assert not (tmp_path / "t.png").exists()
    r = runner.invoke(info_main, [str(pose_only_dataset), "--topic", "pose=/odom"])
    assert r.exit_code == 2 and "--topic is for a recording" in r.output
    r = runner.invoke(info_main, [str(pose_only_dataset), "--plot", str(tmp_path / "t.xyz")])
    assert r.exit_code == 2 and ".png" in r.output
