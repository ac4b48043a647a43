"""Options of egonav-synth and egonav-build-vm shown by what they change, through the commands
themselves: --drift (a random walk of the stated size on the odometry), --joints (the leg
joints, in the recording and in the frames), and --voxel, --cell-deg and --no-fill-holes (how
many points the panoramas are rendered from, and what they fill)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from egonav_cli.build_vm import main as build_vm_main
from egonav_cli.synth import main as synth_main
from mcap.reader import make_reader
from scipy.spatial.transform import Rotation

from egonav_data import IngestConfig, ingest, load_frames
from egonav_data.stages.panorama import EMPTY_DEPTH
from egonav_data.store.reads import load_panoramas

JOINTS = ["hip_left", "knee_left", "hip_right", "knee_right"]


def _synth(out: Path, *extra: str) -> dict:
    """egonav-synth of a 6 s walk (64x48, RGB-D at 5 Hz, poses at 100 Hz, seed 1)."""
    args = ["-o", str(out), "--duration", "6", "--resolution", "64x48", "--rgbd-hz", "5",
            "--pose-hz", "100", "--seed", "1", "--no-semantic", *extra]  # fmt: skip
    r = CliRunner().invoke(synth_main, args)
    assert r.exit_code == 0, r.output
    return json.loads(Path(f"{out}.json").read_text())


@pytest.fixture(scope="module")
def walks(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The same walk without drift (with --joints), and with --drift 0.2 and 0.4."""
    folder = tmp_path_factory.mktemp("walks")
    paths = {
        "none": folder / "steady.mcap",
        "d2": folder / "d2.mcap",
        "d4": folder / "d4.mcap",
    }
    _synth(paths["none"], "--joints")
    _synth(paths["d2"], "--drift", "0.2")
    _synth(paths["d4"], "--drift", "0.4")
    return paths


def _frames(src: Path, out: Path) -> dict[str, np.ndarray]:
    report = ingest([src], out, IngestConfig(pose_only=True))
    assert report.ok, report.summary()
    return load_frames(out)


def test_drift_is_a_random_walk_of_the_size_asked(walks: dict[str, Path], tmp_path: Path) -> None:
    """--drift D adds to the odometry a random walk of D m per square-root second in x and y
    (and a slow one in yaw), the same walk for the same seed: drift 0.4 is twice drift 0.2,
    height is untouched, and steps of 50 ms spread as D * sqrt(0.05 s)."""
    truth = json.loads(Path(f"{walks['none']}.json").read_text())
    f0 = _frames(walks["none"], tmp_path / "none")
    f2 = _frames(walks["d2"], tmp_path / "d2")
    f4 = _frames(walks["d4"], tmp_path / "d4")
    np.testing.assert_array_equal(f2["t_ns"], f0["t_ns"])
    # no drift: the route of the truth file
    t_s = (f0["t_ns"] - truth["start_ns"]) / 1e9
    rt, rp = np.array(truth["route"]["t_s"]), np.array(truth["route"]["position_m"])
    route = np.stack([np.interp(t_s, rt, rp[:, k]) for k in range(3)], axis=1)
    np.testing.assert_allclose(f0["position_m"], route, atol=2e-6)
    d2 = f2["position_m"] - f0["position_m"]
    d4 = f4["position_m"] - f0["position_m"]
    np.testing.assert_allclose(d4, 2 * d2, atol=1e-9)
    np.testing.assert_allclose(d2[:, 2], 0.0, atol=1e-12)
    assert np.abs(d2[:, :2]).max() > 0.05
    steps = np.diff(d2[:, :2], axis=0)
    assert steps.std() == pytest.approx(0.2 * np.sqrt(0.05), rel=0.2)
    # yaw wanders too, in proportion
    yaw = [Rotation.from_quat(f["orientation_xyzw"]).as_euler("ZYX")[:, 0] for f in (f0, f2, f4)]
    dy2, dy4 = np.unwrap(yaw[1] - yaw[0]), np.unwrap(yaw[2] - yaw[0])
    assert np.abs(dy2).max() > 1e-3
    np.testing.assert_allclose(dy4, 2 * dy2, atol=1e-9)


def test_joints_are_recorded_and_ingested(walks: dict[str, Path], tmp_path: Path) -> None:
    """--joints writes /joint_states with every pose (hips and knees of a gait: the hips
    swing opposite, the knees bend and never straighten past 0.1 rad); ingest puts them on
    the frames by name. Without --joints there is neither the topic nor the column."""

    def topics(path: Path) -> dict[str, int]:
        with path.open("rb") as fh:
            summary = make_reader(fh).get_summary()
        assert summary is not None and summary.statistics is not None
        counts = summary.statistics.channel_message_counts
        return {ch.topic: counts.get(cid, 0) for cid, ch in summary.channels.items()}

    with_joints, without = topics(walks["none"]), topics(walks["d2"])
    assert with_joints["/joint_states"] == with_joints["/t265/odom/sample"] == 601
    assert "/joint_states" not in without
    report = ingest([walks["none"]], tmp_path / "ds", IngestConfig(pose_only=True))
    assert report.ok, report.summary()
    marker = json.loads((tmp_path / "ds/meta/recordings/steady.json").read_text())
    assert marker["joint_names"] == JOINTS and marker["roles"]["joints"] == "/joint_states"
    f = load_frames(tmp_path / "ds")
    j = f["joint_positions_rad"]
    assert j.shape == (len(f["t_ns"]), 4)
    np.testing.assert_allclose(j[:, 0], -j[:, 2], atol=1e-12)  # the hips swing opposite
    assert np.ptp(j[:, 0]) > 0.3 and j[:, [1, 3]].min() >= 0.1 - 1e-12
    assert np.ptp(j[:, 1]) > 0.3
    g = _frames(walks["d2"], tmp_path / "nojoints")
    assert "joint_positions_rad" not in g


@pytest.fixture(scope="module")
def vm_source(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3 s walk at 160x120, ingested: enough pixels a keyframe for the thinning to bite."""
    folder = tmp_path_factory.mktemp("vm")
    src = folder / "w.mcap"
    args = ["-o", str(src), "--duration", "3", "--resolution", "160x120", "--rgbd-hz", "10",
            "--pose-hz", "100", "--seed", "1"]  # fmt: skip
    r = CliRunner().invoke(synth_main, args)
    assert r.exit_code == 0, r.output
    assert ingest([src], folder / "ds").ok
    return folder / "ds"


def _build(vm_source: Path, out: Path, *args: str) -> tuple[float, int]:
    """egonav-build-vm with `args` on a copy: (mean points a panorama, filled pixels)."""
    shutil.copytree(vm_source, out)
    r = CliRunner().invoke(build_vm_main, [str(out), "--segmenter", "groundtruth", "-q", *args])
    assert r.exit_code == 0, r.output
    marker = json.loads((out / "meta/recordings/w.json").read_text())["vm"]
    panos = load_panoramas(out, "w")
    return marker["mean_points_per_panorama"], int((panos[:, 3] != EMPTY_DEPTH).sum())


def test_voxel_and_cell_deg_set_how_many_points_the_panoramas_hold(
    vm_source: Path, tmp_path: Path
) -> None:
    """Thinning cells of --cell-deg degrees at their distance, capped at --voxel metres:
    --voxel 0 keeps every point; a smaller cap keeps more points (and fills more panorama
    pixels) than a larger; so does a finer --cell-deg. --no-fill-holes fills fewer pixels
    from the same points."""
    fine = ("--cell-deg", "2")
    every = _build(vm_source, tmp_path / "v0", "--voxel", "0", *fine)
    v05 = _build(vm_source, tmp_path / "v05", "--voxel", "0.05", *fine)
    v20 = _build(vm_source, tmp_path / "v20", "--voxel", "0.2", *fine)
    assert every[0] > v05[0] > v20[0] and every[1] > v05[1] > v20[1]
    c0 = _build(vm_source, tmp_path / "c0", "--voxel", "0.2", "--cell-deg", "0")
    c1 = _build(vm_source, tmp_path / "c1", "--voxel", "0.2", "--cell-deg", "1")
    assert c0[0] == every[0] and c0[0] > c1[0] > v20[0]
    holes = _build(vm_source, tmp_path / "holes", "--voxel", "0.2", *fine, "--no-fill-holes")
    assert holes[0] == v20[0] and holes[1] < v20[1]
