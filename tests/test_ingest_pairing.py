"""Colour is paired with the depth image it was taken with: the colour nearest the depth's own
stamp (not the frame's), within color_depth_tolerance_s; the keyframe's pose is at the depth's
stamp; depth images without colour are counted."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from egonav_data import Dataset, IngestConfig, ingest, load_keyframes
from egonav_data.errors import ConfigError
from egonav_data.store.layout import decode_color_jpeg

from .rigs import T0, add_odom, camera_rig

SPEED = 2.0  # m/s along x: a keyframe every half second
DURATION_S = 5.0
# depth at 10 Hz, 24 ms after the grid's 50 ms ticks; for each, two colour images: A 34 ms
# before it (nearer the frame's time) and B 12 ms after it (nearer the depth's own time)
DEPTH_S = [0.024 + 0.1 * n for n in range(48)]
A_VALUE, B_VALUE = 40, 210
NO_B_FROM = 30  # from this depth image on, no B: those depth images have no partner


def _write(path: Path) -> Path:
    events = [(k / 100.0, "pose", 0) for k in range(int(DURATION_S * 100) + 1)]
    for n, t in enumerate(DEPTH_S):
        events.append((t, "depth", n))
        events.append((t - 0.034, "color", A_VALUE))
        if n < NO_B_FROM:
            events.append((t + 0.012, "color", B_VALUE))
    with camera_rig(path) as w:
        m = w.msgs
        info = m.camera_info(T0, "cam", 32, 24, 30.0, 30.0, 16.0, 12.0)
        w.add("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", T0, info)
        for t_s, kind, value in sorted(events):
            t = T0 + round(t_s * 1e9)
            if kind == "pose":
                add_odom(w, t, np.array([SPEED * t_s, 0.0, 1.2]))
            elif kind == "color":
                img = m.image(t, "cam", np.full((24, 32, 3), value, np.uint8), "rgb8")
                w.add("/camera/color/image_raw", "sensor_msgs/msg/Image", t, img)
            else:
                img = m.image(t, "cam", np.full((24, 32), 2000, np.uint16), "16UC1")
                w.add("/camera/depth/image_rect_raw", "sensor_msgs/msg/Image", t, img)
    return path


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _write(tmp_path_factory.mktemp("pair") / "pair.mcap")


def test_colour_is_the_one_taken_with_the_depth(rig: Path, tmp_path: Path) -> None:
    r = ingest([rig], tmp_path / "ds")
    rec = r.recordings[0]
    assert rec.status == "done", rec.reason
    k = load_keyframes(tmp_path / "ds", images=True)
    assert len(k["frame_index"]) >= 4
    depth_ns = T0 + np.round(np.array(DEPTH_S) * 1e9).astype(np.int64)
    for i in range(len(k["frame_index"])):
        # the keyframe's image time is a depth image's stamp, and its pose is at that stamp
        t_img = int(k["image_t_ns"][i])
        assert t_img in depth_ns
        assert k["T_world_camera"][i][0, 3] == pytest.approx(SPEED * (t_img - T0) / 1e9, abs=1e-6)
        assert t_img < depth_ns[NO_B_FROM]  # only depth images with a partner
        # its colour is B (12 ms from the depth), not A (nearer the frame's time)
        rgb = decode_color_jpeg(k["color_jpeg"][i])
        assert abs(float(rgb.mean()) - B_VALUE) < 3, (i, rgb.mean())
    # the depth images left without colour are counted, in the report and the marker
    assert rec.unpaired_depth == len(DEPTH_S) - NO_B_FROM
    marker = Dataset.open(tmp_path / "ds").marker(rec.recording_id)
    assert marker is not None
    assert marker["counts"]["unpaired_depth"] == len(DEPTH_S) - NO_B_FROM
    assert "18 depth images without a colour image" in r.summary()


def test_a_wider_bound_pairs_the_rest(rig: Path, tmp_path: Path) -> None:
    rec = ingest([rig], tmp_path / "ds", IngestConfig(color_depth_tolerance_s=0.04)).recordings[0]
    assert rec.status == "done" and rec.unpaired_depth == 0
    k = load_keyframes(tmp_path / "ds", images=True)
    late = k["image_t_ns"] >= T0 + round(DEPTH_S[NO_B_FROM] * 1e9)
    assert late.any()  # the walk's last seconds have keyframes now, with colour A
    for i in np.flatnonzero(late):
        assert abs(float(decode_color_jpeg(k["color_jpeg"][i]).mean()) - A_VALUE) < 3


def test_the_bound_is_checked() -> None:
    with pytest.raises(ConfigError, match="color_depth_tolerance_s must be a positive number"):
        IngestConfig(color_depth_tolerance_s=0)
    assert IngestConfig().color_depth_tolerance_s == 0.02


def test_no_pair_within_the_bound_names_the_setting_that_pairs_them(
    rig: Path, tmp_path: Path
) -> None:
    """A bound under the rig's 12 ms: no keyframe, and the warning gives the value to pass;
    passed, it makes keyframes."""
    cfg = IngestConfig(color_depth_tolerance_s=0.01)
    rec = ingest([rig], tmp_path / "tight", cfg).recordings[0]
    (told,) = [w for w in rec.warnings if w.startswith("no keyframe")]
    assert "0.012 s apart" in told
    value = told.rsplit("--set color_depth_tolerance_s=", 1)[1]
    assert float(value) == pytest.approx(0.024)
    rec = ingest(
        [rig], tmp_path / "fixed", IngestConfig(color_depth_tolerance_s=float(value))
    ).recordings[0]
    assert rec.status == "done" and rec.keyframes > 0
