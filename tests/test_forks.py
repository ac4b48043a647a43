"""Fork windows of synthetic recordings (egonav_model.forks): the dataset's W is the synthetic
world, the branches land in E(t) where the truth walks, a sample along another branch covers
it, drift is aligned through the route, and recordings without a sidecar give a reason."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest

from egonav_data import DatasetReader, ingest
from egonav_data.synth import SynthConfig, write_synthetic_recording
from egonav_model import metrics as M
from egonav_model.errors import ConfigError
from egonav_model.forks import ForkScan, ForkWindow, fork_windows
from egonav_model.windows import RecordingKey, Windows, WindowSpec

SPEC = WindowSpec(100, 100, 20.0)  # the paper's 5 s + 5 s
DEMO = SynthConfig(duration_s=30.0, width=64, height=48, seed=2, threads=1)
"""egonav-demo's default walk (seed 2, 30 s: a T fork at 18 s), at a tiny resolution."""
LONG = SynthConfig(
    duration_s=41.0, width=64, height=48, seed=2, rgbd_hz=10.0, pose_hz=100.0, threads=1
)
"""The same scene walked on to a side fork at 36 s, reached heading south (yaw -90 deg)."""
DRIFT = SynthConfig(**{**vars(LONG), "drift_m_per_sqrt_s": 0.05})
AHEAD, LEFT, RIGHT = (1.0, 0.0), (0.0, 1.0), (0.0, -1.0)
WAYS = {
    0: {"kind": "T", "taken": RIGHT, "other": LEFT},
    1: {"kind": "side", "taken": AHEAD, "other": RIGHT},
}
"""Each fork's branches as seen in E(t): fork 0 is reached heading east and the walk turns south
(right), the stub goes north (left); fork 1 is reached heading south and the walk goes straight
on, the stub goes west (right)."""


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    folder = tmp_path_factory.mktemp("forks")
    paths = {"walk": DEMO, "walk_long": LONG, "walk_drift": DRIFT}
    truth = {
        rid: write_synthetic_recording(folder / f"{rid}.mcap", cfg) for rid, cfg in paths.items()
    }
    report = ingest([folder / f"{rid}.mcap" for rid in paths], folder / "ds")
    assert report.ok, report.summary()
    reader = DatasetReader(folder / "ds")
    assert reader.recordings() == sorted(paths)
    scans = {rid: fork_windows(reader, rid, SPEC) for rid in paths}
    return {
        "folder": folder,
        "reader": reader,
        "truth": truth,
        "scans": scans,
        "scan": scans["walk"],
    }


def _check_ways(fw: ForkWindow) -> None:
    """The branches point the way the walk saw them (pins the rotation of world into E(t))."""
    way = WAYS[fw.fork_id]
    assert fw.kind == way["kind"] and len(fw.branches) == 2
    for j, b in enumerate(fw.branches):
        d = (b[-1] - b[0])[:2] / np.linalg.norm((b[-1] - b[0])[:2])
        want = way["taken"] if j == fw.taken else way["other"]
        assert d @ want > math.cos(math.radians(10)), (fw.fork_id, j, d)


class _Reader:
    """A reader whose marker names another source, or whose frames are moved in W."""

    def __init__(self, reader: DatasetReader, source: str | None = None, shift: float = 0.0):
        self.dataset, self._r, self._source, self._shift = reader.dataset, reader, source, shift

    def marker(self, rid: str) -> dict[str, Any]:
        m = self._r.marker(rid)
        return {**m, "source": self._source} if self._source is not None else m

    def frames(self, rid: str) -> dict[str, Any]:
        f = dict(self._r.frames(rid))
        f["position_m"] = f["position_m"] + np.array([self._shift, 0.0, 0.0])
        return f


def _truths(reader: DatasetReader, rid: str, scan: ForkScan) -> list[np.ndarray]:
    """The truth future (F, 3) in E(t) of each fork window, as the evaluation's windows give it."""
    w = Windows(
        [reader], SPEC, split=None, recordings=[RecordingKey(str(reader.dataset.root), rid)]
    )
    row = {int(t): i for i, t in enumerate(w.index[:, 1])}
    return [w[row[fw.frame_index]]["future"][:, :3].astype(np.float64) for fw in scan]


def test_the_dataset_world_is_the_synthetic_world(data: dict[str, Any]) -> None:
    f = data["reader"].frames("walk")
    route = data["truth"]["walk"]["route"]
    t_s = (f["t_ns"] - data["truth"]["walk"]["start_ns"]) / 1e9
    assert np.allclose(t_s, route["t_s"][: len(t_s)], atol=1e-6)  # one 20 Hz grid
    pos = np.asarray(route["position_m"])[: len(t_s)]
    assert np.abs(f["position_m"] - pos).max() < 1e-3
    q = f["orientation_xyzw"]  # the body's heading is the route's yaw
    yaw = np.arctan2(
        2 * (q[:, 3] * q[:, 2] + q[:, 0] * q[:, 1]), 1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2)
    )
    dyaw = (yaw - np.asarray(route["yaw_rad"])[: len(t_s)] + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(dyaw).max() < 1e-3
    assert data["scan"].alignment == "identity"


def test_truth_future_follows_the_taken_branch_and_only_it(data: dict[str, Any]) -> None:
    scan = data["scan"]  # the demo's walk
    assert scan.reason is None and scan.forks == 3 and scan.passed == 1
    assert len(scan) >= 5, len(scan)
    long = data["scans"]["walk_long"]
    assert long.reason is None and long.passed == 2
    assert {fw.fork_id for fw in long} == {0, 1}
    for rid in ("walk", "walk_long"):
        scan = data["scans"][rid]
        for fw, truth in zip(scan, _truths(data["reader"], rid, scan), strict=True):
            assert M.branch_assignments(truth[None], fw.branches).tolist() == [fw.taken]
            assert M.branch_coverage(truth[None], fw.branches, fw.taken) == (True, False)
            centre = fw.branches[0][0]
            for b in fw.branches:
                assert np.allclose(b[0], centre) and abs(b[0, 2]) < 0.15  # torso height, level
            # the fork straight ahead, as far as the scan says
            assert abs(centre[1]) < 0.3 and math.isclose(centre[0], fw.distance_m, abs_tol=0.3)
            assert fw.distance_m >= 1.0 and fw.progress_m >= 1.5
            _check_ways(fw)


def test_a_sample_along_another_branch_covers_it(data: dict[str, Any]) -> None:
    scan = data["scans"]["walk_long"]
    for fw, truth in zip(scan, _truths(data["reader"], "walk_long", scan), strict=True):
        other = 1 - fw.taken
        b = fw.branches[other]
        goal = b[0] + 3.0 * (b[-1] - b[0]) / np.linalg.norm(b[-1] - b[0])
        n = len(truth)  # to the fork, then 3 m along the other branch
        sample = np.concatenate(
            [np.linspace(np.zeros(3), b[0], n - n // 2), np.linspace(b[0], goal, n // 2)]
        )
        assert M.branch_assignments(sample[None], fw.branches).tolist() == [other]
        assert M.branch_coverage(sample[None], fw.branches, fw.taken) == (False, False)
        both = np.stack([sample, truth])
        assert M.branch_coverage(both, fw.branches, fw.taken) == (True, True)


def test_drift_is_aligned_through_the_route(data: dict[str, Any]) -> None:
    reader = data["reader"]
    f = reader.frames("walk_drift")
    pos = np.asarray(data["truth"]["walk_drift"]["route"]["position_m"])[: len(f["t_ns"])]
    assert np.abs(f["position_m"] - pos).max() > 0.1  # W is not the world here
    scan = data["scans"]["walk_drift"]
    assert scan.alignment == "route" and scan.reason is None
    assert {fw.fork_id for fw in scan} == {0, 1} and not scan.misaligned
    for fw, truth in zip(scan, _truths(reader, "walk_drift", scan), strict=True):
        assert 0 < fw.alignment_rms_m < 0.25
        assert M.branch_coverage(truth[None], fw.branches, fw.taken) == (True, False)
        _check_ways(fw)


def test_no_sidecar_no_forks_or_another_world_give_a_reason(data: dict[str, Any]) -> None:
    reader, folder = data["reader"], data["folder"]
    moved = fork_windows(_Reader(reader, str(folder / "gone" / "walk.mcap")), "walk", SPEC)
    assert not moved.windows and "no ground-truth sidecar" in (moved.reason or "")
    bare = dict(data["truth"]["walk"])
    bare["branch_choices"] = []
    (folder / "bare.mcap.json").write_text(json.dumps(bare))
    scan = fork_windows(_Reader(reader, str(folder / "bare.mcap")), "walk", SPEC)
    assert not scan.windows and "no fork" in (scan.reason or "")
    shifted = fork_windows(_Reader(reader, shift=1.0), "walk", SPEC)
    assert not shifted.windows and "not the synthetic world" in (shifted.reason or "")
    short = fork_windows(reader, "walk", WindowSpec(100, 40, 20.0))  # 2 s: no branch reached
    assert not short.windows and "no window is at a fork" in (short.reason or "")


def test_candidate_frames(data: dict[str, Any]) -> None:
    reader, scan = data["reader"], data["scan"]
    some = [fw.frame_index for fw in scan][::2]
    got = fork_windows(reader, "walk", SPEC, frames=[*some, 150])
    assert [fw.frame_index for fw in got] == some
    strided = fork_windows(reader, "walk", WindowSpec(100, 100, 20.0, stride=5))
    assert {fw.frame_index for fw in strided} <= {fw.frame_index for fw in scan}
    none = fork_windows(reader, "walk", SPEC, frames=[])
    assert not none.windows and "no window" in (none.reason or "")
    with pytest.raises(ConfigError, match="no whole window"):
        fork_windows(reader, "walk", SPEC, frames=[10])
