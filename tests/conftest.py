"""Shared fixtures: the real sample recordings, and tiny synthetic ones made by our writers."""

from __future__ import annotations

from pathlib import Path

import pytest

from egonav_data.synth import SynthConfig, write_synthetic_recording

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"


def real(*parts: str) -> Path:
    """A path under ../shared/data/real; the test is skipped if the samples are absent."""
    p = REAL.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"real sample data not found at {p}")
    return p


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
