"""Keyframe rule (SPEC §3.1), depth cleanup (§3.2), registration and PNG coding."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from egonav_data.stages.depth import clean_depth, decode_depth_png, encode_depth_png, register_depth
from egonav_data.stages.keyframes import latest_keyframe_index, rotation_angle_deg, select_keyframes
from egonav_data.types import CameraIntrinsics


def _poses(xs: list[float], yaws_deg: list[float]) -> np.ndarray:
    t = np.tile(np.eye(4), (len(xs), 1, 1))
    t[:, :3, :3] = Rotation.from_euler("z", np.array(yaws_deg)[:, None], degrees=True).as_matrix()
    t[:, 0, 3] = xs
    return t


def test_keyframe_on_distance_and_angle_thresholds() -> None:
    xs = [0.0, 0.5, 0.99, 1.01, 1.5, 2.0, 2.02, 2.02, 2.02]
    yaws = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 14.0, 15.5, 16.0]
    n = len(xs)
    is_kf, skipped = select_keyframes(
        _poses(xs, yaws), np.zeros(n, np.int32), np.ones(n, bool), 15.0, 1.0
    )
    # frame 0 first; 3 moved 1.01 m; 7 turned 15.5 deg since frame 3 (and moved 1.01 m? no:
    # 2.02 - 1.01 = 1.01 m at frame 6: keyframe there)
    assert np.flatnonzero(is_kf).tolist() == [0, 3, 6]
    assert skipped == 0
    assert latest_keyframe_index(is_kf).tolist() == [0, 0, 0, 1, 1, 1, 2, 2, 2]


def test_turn_alone_makes_a_keyframe() -> None:
    yaws = [0.0, 10.0, 14.9, 15.1, 20.0, 30.2]
    n = len(yaws)
    is_kf, _ = select_keyframes(
        _poses([0.0] * n, yaws), np.zeros(n, np.int32), np.ones(n, bool), 15.0, 1.0
    )
    assert np.flatnonzero(is_kf).tolist() == [0, 3, 5]
    assert rotation_angle_deg(np.eye(3), _poses([0.0], [30.0])[0, :3, :3]) == pytest.approx(30.0)


def test_candidate_without_images_passes_to_the_next_frame_and_segments_restart() -> None:
    xs = [0.0, 1.2, 1.3, 1.4, 0.0, 0.1]
    has = np.array([True, False, False, True, True, True])
    seg = np.array([0, 0, 0, 0, 1, 1], np.int32)
    is_kf, skipped = select_keyframes(_poses(xs, [0.0] * 6), seg, has, 15.0, 1.0)
    assert np.flatnonzero(is_kf).tolist() == [0, 3, 4]
    assert skipped == 1
    assert latest_keyframe_index(np.array([False, True, False])).tolist() == [-1, 0, 0]


def test_canny_cleanup_removes_a_band_around_depth_edges_only() -> None:
    d = np.full((60, 80), 2.0, np.float32)
    d[:, 40:] = 6.0  # a step: 2 m to 6 m
    out = clean_depth(d)
    removed = np.flatnonzero(out[30] == 0)
    assert removed.size > 0
    # the 10x10 dilation removes about 10 px around the step, nothing far from it
    assert removed.min() >= 40 - 10 and removed.max() <= 40 + 10
    assert np.all(out[:, :25] == 2.0) and np.all(out[:, 55:] == 6.0)
    # a smooth ramp (a floor seen at a slant) has no edge: nothing removed
    ramp = np.tile(np.linspace(1.0, 3.0, 80, dtype=np.float32), (60, 1))
    assert np.count_nonzero(clean_depth(ramp) == 0) == 0


def test_canny_at_a_wider_width_cuts_a_band_of_its_pixels_and_keeps_far_floor() -> None:
    """`at_width`: Canny and the 10 px dilation at 2.65x the width, so the band around a step
    is 10 / 2.65 px of the image, and a synthetic D455 view at 320x240 keeps its 4-6 m depth,
    which the cleanup at its own width cuts whole (the floor's gradient reads as an edge)."""
    d = np.full((60, 80), 2.0, np.float32)
    d[:, 40:] = 6.0
    removed = np.flatnonzero(clean_depth(d, at_width=212)[30] == 0)
    assert removed.size > 0 and removed.min() >= 40 - 6 and removed.max() <= 40 + 6
    assert removed.size < np.flatnonzero(clean_depth(d)[30] == 0).size
    assert np.array_equal(clean_depth(d, at_width=80), clean_depth(d))  # not wider: as before
    assert np.array_equal(clean_depth(d, at_width=40), clean_depth(d))

    from egonav_data.synth import SynthConfig

    from .rigs import synthetic_depth_views

    cfg = SynthConfig(duration_s=30.0, seed=2100, width=320, height=240, outdoor_share=0.0)
    kept = np.zeros((2, 2))  # [own width, 848] x [far pixels, kept]
    near = np.zeros((2, 2))
    for true, noisy in synthetic_depth_views(cfg, 50, 6):
        far = (noisy > 0) & (true >= 4.0) & (true < 6.0)
        close = (noisy > 0) & (true < 2.0)
        for j, width in enumerate((0, 848)):
            out = clean_depth(noisy, at_width=width) > 0
            kept[j] += [far.sum(), (far & out).sum()]
            near[j] += [close.sum(), (close & out).sum()]
    assert kept[0, 0] > 5000
    own, wide = kept[:, 1] / kept[:, 0]
    assert own < 0.05 and wide > 0.3, (own, wide)
    assert near[1, 1] / near[1, 0] > 0.97


def test_depth_png_round_trip_in_millimetres() -> None:
    d = np.array([[0.0, 1.2344, 10.0], [65.535, 70.0, np.nan]], np.float32)
    back = decode_depth_png(encode_depth_png(d))
    np.testing.assert_allclose(back, [[0.0, 1.234, 10.0], [65.535, 0.0, 0.0]], atol=6e-4)


def test_register_depth_identity_and_shifted_camera() -> None:
    cam = CameraIntrinsics(100.0, 100.0, 40.0, 30.0, 80, 60)
    d = np.full((60, 80), 2.0, np.float32)
    same = register_depth(d, cam, cam, np.eye(4))
    np.testing.assert_allclose(same, d)
    # the colour camera 0.2 m to the right (+x): a point at x=0 appears 10 px to the left
    t_cd = np.eye(4)
    t_cd[0, 3] = -0.2
    d2 = np.zeros((60, 80), np.float32)
    d2[30, 40] = 2.0
    out = register_depth(d2, cam, cam, t_cd)
    v, u = np.nonzero(out)
    assert v.tolist() == [30] and u.tolist() == [30]
    # a longer focal length fills every pixel (no cracks between splatted samples)
    tele = CameraIntrinsics(160.0, 160.0, 40.0, 30.0, 80, 60)
    assert np.all(register_depth(d, cam, tele, np.eye(4)) == 2.0)
