"""Ingest config: validation with clear messages, TOML, hashing."""

from __future__ import annotations

from pathlib import Path

import pytest

from egonav_data.config import IngestConfig
from egonav_data.errors import ConfigError


def test_defaults_follow_the_spec() -> None:
    c = IngestConfig()
    assert (c.fps, c.max_gap_s, c.keyframe_angle_deg, c.keyframe_distance_m) == (20, 0.25, 15, 1)
    assert (c.canny_low, c.canny_high, c.canny_dilate_px, c.depth_max_m) == (25, 32, 10, 10)
    assert c.grid_step_ns == 50_000_000 and c.world_up == "+z"


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"fps": 0}, "fps must be a positive number, got 0"),
        ({"max_gap_s": 0.01}, "shorter than one grid step"),
        ({"world_up": "up"}, "world_up must be one of"),
        ({"topics": {"camera": "/x"}}, "unknown role"),
        ({"camera_extrinsic": (0, 0, 0, 0, 0, 0, 2)}, "unit"),
        ({"intrinsics": (1, 2, 3)}, "4 positive numbers"),
        ({"canny_low": 40, "canny_high": 30}, "canny_low <= canny_high"),
        ({"canny_width": 8}, "canny_width must be 0"),
        ({"pose_only": True, "static_pose": True}, "exclude each other"),
        ({"time_source": "wall"}, "time_source must be one of"),
    ],
)
def test_bad_values_name_the_value(changes: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        IngestConfig(**changes)


def test_toml_round_trip_and_hash(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text(
        '[ingest]\nworld_up = "-y"\nkeyframe_distance_m = 0.5\n'
        '[ingest.topics]\npose = "/t265/odom/sample"\n'
    )
    c = IngestConfig.from_toml(f)
    assert c.world_up == "-y" and c.keyframe_distance_m == 0.5
    assert c.topics == {"pose": "/t265/odom/sample"}
    assert IngestConfig.from_dict(c.to_dict()) == c
    assert c.hash() == IngestConfig.from_dict(c.to_dict()).hash()
    assert c.hash() != IngestConfig().hash()
    assert IngestConfig(world_up="y").world_up == "+y"
    # the defaults hash as they did before canny_width came (datasets are not made again);
    # the setting itself changes what is written, so it changes the hash
    assert IngestConfig().hash() == "8773f037ca526ce2"
    assert IngestConfig(canny_width=848).hash() != IngestConfig().hash()


def test_toml_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        IngestConfig.from_toml(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("fps = = 3")
    with pytest.raises(ConfigError, match="not valid TOML"):
        IngestConfig.from_toml(bad)
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("keyframe_degrees = 10\n")
    with pytest.raises(ConfigError, match="unknown config key.*keyframe_degrees.*valid keys"):
        IngestConfig.from_toml(unknown)
