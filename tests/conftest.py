"""Shared fixtures: the real sample recordings, and tiny synthetic ones made by our writers."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from egonav_data.synth import SynthConfig, write_synthetic_recording

REAL_DATA_ENV = "EGONAV_REAL_DATA"
"""Names the folder of the real sample recordings. Where it is set the data is required: a
test that finds its sample missing fails instead of skipping (CI sets it, `.ci/run`)."""
DEFAULT_REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"


def _real_root() -> tuple[Path, bool]:
    """The sample folder and whether it is required (named by EGONAV_REAL_DATA)."""
    named = os.environ.get(REAL_DATA_ENV, "").strip()
    if named:
        return Path(named).expanduser().resolve(), True
    return DEFAULT_REAL, False


REAL, REAL_REQUIRED = _real_root()
_skipped_for_real_data: list[str] = []
"""The tests skipped because a real sample was missing: reported at the session's end."""


def real(*parts: str) -> Path:
    """A path under the real sample folder (EGONAV_REAL_DATA, else ../shared/data/real).

    A missing sample skips the test, loudly (listed at the end of the run); where
    EGONAV_REAL_DATA names the folder, it fails the test instead."""
    p = REAL.joinpath(*parts)
    if p.exists():
        return p
    if REAL_REQUIRED:
        pytest.fail(
            f"{REAL_DATA_ENV}={REAL} is set, but the real sample {p} does not exist; point "
            f"{REAL_DATA_ENV} at the sample recordings (../shared/data/real) or unset it to "
            "skip the tests that need them",
            pytrace=False,
        )
    test = os.environ.get("PYTEST_CURRENT_TEST", "").split(" (")[0]
    _skipped_for_real_data.append(test or str(p))
    pytest.skip(
        f"real sample data not found at {p}; set {REAL_DATA_ENV} to the folder of the "
        "sample recordings to run this test"
    )


def pytest_configure(config: pytest.Config) -> None:
    """Skipped tests are listed with their reasons (as `-rs` does)."""
    chars = config.option.reportchars or ""
    if not any(c in chars for c in "saAN"):  # N: the user asked for no summary
        config.option.reportchars = chars + "s"


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    """Say at the end, in a line of its own, how many tests the absent real data skipped."""
    if not _skipped_for_real_data:
        return
    n = len(_skipped_for_real_data)
    terminalreporter.write_sep(
        "!", f"{n} test(s) skipped: no real sample data at {REAL}", yellow=True, bold=True
    )
    for name in _skipped_for_real_data:
        terminalreporter.write_line(f"  {name}")
    terminalreporter.write_line(
        f"They alone cover the 7-Scenes, TUM-trajectory and ETH/UCY readers, tf-chain poses and "
        f"the RealSense bag. Set {REAL_DATA_ENV}=/path/to/shared/data/real to run them "
        "(`.ci/run` requires them)."
    )


TINY = SynthConfig(duration_s=4.0, width=96, height=64, rgbd_hz=10.0, pose_hz=100.0)


@pytest.fixture(scope="session")
def tiny_mcap(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 4 s synthetic walk: MCAP, 96x64 RGB-D at 10 Hz, odometry at 100 Hz, /tf_static."""
    path = tmp_path_factory.mktemp("rec") / "walk.mcap"
    write_synthetic_recording(path, TINY)
    return path


@pytest.fixture(scope="session")
def tiny_recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The same 4 s walk in every container we write: mcap, ros1-bag, ros2-bag."""
    folder = tmp_path_factory.mktemp("formats")
    out = {}
    for fmt, name in (("mcap", "walk.mcap"), ("ros1-bag", "walk.bag"), ("ros2-bag", "walk_ros2")):
        out[fmt] = folder / name
        write_synthetic_recording(out[fmt], TINY, fmt)
    return out


def assert_keyframe_rule(frames: dict, keyframes: dict, max_late: int = 0) -> None:
    """Keyframes obey SPEC §3.1: the first frame, then the first frame (with images; at most
    `max_late` frames after) where the camera turned > 15 deg or moved > 1 m since the last."""
    from egonav_data.geometry import invert, matrix
    from egonav_data.stages.keyframes import rotation_angle_deg

    kf = keyframes["frame_index"]
    t_wc = keyframes["T_world_camera"]
    assert kf[0] == 0
    t_wb = matrix(frames["position_m"], frames["orientation_xyzw"])
    t_bc = invert(t_wb[int(kf[0])]) @ t_wc[0]
    cams = t_wb @ t_bc
    for j in range(len(kf) - 1):
        a, b = int(kf[j]), int(kf[j + 1])
        if frames["segment_id"][a] != frames["segment_id"][b]:
            continue
        fired = [
            i
            for i in range(a + 1, b + 1)
            if rotation_angle_deg(cams[a][:3, :3], cams[i][:3, :3]) > 15.0
            or np.linalg.norm(cams[i][:3, 3] - cams[a][:3, 3]) > 1.0
        ]
        assert fired, f"keyframe {j + 1} at frame {b} without the rule firing"
        assert b - fired[0] <= max_late, (j, b, fired[0])


def snapshot(root: Path) -> dict[str, bytes]:
    """Every file under `root` and its bytes: to show a refused run left a dataset as it was."""
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


@pytest.fixture(scope="session")
def built_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two 6 s synthetic walks (train and test split, the second under a numeric name),
    ingested, their visual memory built from ground-truth classes. Read-only: copy it
    (`copy_dataset`) before changing it."""
    from egonav_data import ingest
    from egonav_data.pipeline.build_vm import VmConfig, build_vm

    folder = tmp_path_factory.mktemp("built")
    recs = []
    for name, split, seed in (("walk.mcap", "train", 1), ("0001.mcap", "test", 2)):
        cfg = SynthConfig(duration_s=6.0, width=96, height=64, seed=seed, split=split)
        write_synthetic_recording(folder / name, cfg)
        recs.append(folder / name)
    report = ingest(recs, folder / "ds")
    assert report.ok, report.summary()
    vm = build_vm(folder / "ds", VmConfig(segmenter="groundtruth"))
    assert vm.ok, vm.summary()
    return folder / "ds"


def copy_dataset(src: Path, dst: Path) -> Path:
    """A writable copy of a fixture's dataset."""
    import shutil

    shutil.copytree(src, dst)
    return dst


@pytest.fixture(scope="session")
def split_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three 8 s synthetic walks, one each of train, val and test, 64x48, ingested with their
    visual memory built from ground-truth classes. Read-only."""
    from egonav_data import ingest
    from egonav_data.pipeline.build_vm import VmConfig, build_vm

    folder = tmp_path_factory.mktemp("splits")
    recs = []
    for split, seed in (("train", 1), ("val", 2), ("test", 3)):
        cfg = SynthConfig(duration_s=8.0, width=64, height=48, seed=seed, split=split)
        write_synthetic_recording(folder / f"{split}.mcap", cfg)
        recs.append(folder / f"{split}.mcap")
    assert ingest(recs, folder / "ds").ok
    assert build_vm(folder / "ds", VmConfig(segmenter="groundtruth")).ok
    return folder / "ds"


SHORT_TOML = """
base = "tiny"
past_steps = 20
future_steps = 20
[train]
checkpoint_every = 5
val_every = 5
batch_size = 8
"""
"""A tiny model over 1 s + 1 s windows, checkpointed every 5 steps: for training tests."""
