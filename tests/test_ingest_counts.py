"""Nothing is lost without a count: pose samples too sparse for a frame, poses that
--static-pose leaves unused, and a summary whose numbers add up as a person reads them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_typestore

from egonav_data import IngestConfig, ingest, open_recording
from egonav_data.types import DropCounts, IngestReport, RecordingReport

from .conftest import real
from .rigs import T0, add_odom, camera_rig

STEP_NS = 50_000_000


def _amcl_stamps_ns(path: Path) -> np.ndarray:
    """The /amcl_pose header stamps, read with the mcap library and rosbags' CDR decoder."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    out = []
    with path.open("rb") as fh:
        for _, _, msg in make_reader(fh).iter_messages(topics=["/amcl_pose"]):
            m = store.deserialize_cdr(msg.data, "geometry_msgs/msg/PoseWithCovarianceStamped")
            out.append(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec)
    return np.sort(np.array(out, np.int64))


def _expected_unframed(t: np.ndarray, gap_ns: int) -> tuple[int, int]:
    """(samples that make no frame, frames), one stretch at a time, by hand: a stretch
    between pauses over gap_ns makes the frames at the multiples of 50 ms inside it."""
    lost = frames = 0
    start = 0
    for i in range(1, len(t) + 1):
        if i == len(t) or t[i] - t[i - 1] > gap_ns:
            a, b = int(t[start]), int(t[i - 1])
            n = b // STEP_NS - (a - 1) // STEP_NS  # grid times in [a, b]
            frames += n
            lost += (i - start) if n == 0 else 0
            start = i
    return lost, frames


def test_a_slow_pose_stream_counts_what_made_no_frame_and_names_the_setting(
    tmp_path: Path,
) -> None:
    src = real("evo_pose_bags", "nav2_turtlebot.mcap")
    stamps = _amcl_stamps_ns(src)
    assert stamps.size == 135
    lost, frames = _expected_unframed(stamps, 250_000_000)
    cfg = IngestConfig(pose_only=True, topics={"pose": "/amcl_pose"})
    report = ingest([src], tmp_path / "ds", cfg)
    (r,) = report.recordings
    assert r.status == "done", r.reason
    assert (r.frames, r.dropped.short_stretch) == (frames, lost) == (21, 114)
    assert r.dropped.total() == lost  # in the count of dropped messages, not beside it
    # every 50 ms frame is one sample on the grid here: 21 one-frame segments, 20 gaps
    assert (r.segments, r.tracks, r.gaps) == (21, 1, 20)
    assert r.dropped.short_stretch_s > 60  # most of the 97 s
    summary = report.summary()
    assert "dropped messages: 114" in summary
    assert "21 frames in 21 segments (1 track, 20 gaps" in summary
    assert f"114 pose sample(s) ({r.dropped.short_stretch_s:.1f} s)" in summary
    (slow,) = [w for w in r.warnings if "slower than the grid can use" in w]
    assert slow.startswith("/amcl_pose: poses come at 1.7 Hz (a median 0.60 s apart")
    assert "max_gap_s=0.25 s" in slow and "--max-gap 0.9 (max_gap_s in a config)" in slow
    promised = int(slow.split("would keep ")[1].split()[0])
    # the setting it names keeps what it says it keeps
    again = ingest([src], tmp_path / "wide", cfg.replace(max_gap_s=0.9)).recordings[0]
    assert again.status == "done", again.reason
    assert (
        again.dropped.short_stretch == lost - promised == _expected_unframed(stamps, 9 * 10**8)[0]
    )
    assert again.frames > 10 * r.frames


def test_isolated_samples_are_counted_and_gaps_add_up(tmp_path: Path) -> None:
    """1 s at 100 Hz, four lone samples 0.5 s apart off the grid, 1 s at 100 Hz: the lone
    ones make no frame and are counted with the time they span; one gap, two segments."""
    lone_s = [1.513, 2.013, 2.513, 3.013]
    times_s = [i / 100 for i in range(101)] + lone_s + [3.5 + i / 100 for i in range(101)]
    path = tmp_path / "lone.mcap"
    with camera_rig(path) as w:
        for t_s in times_s:
            add_odom(w, T0 + round(t_s * 1e9), np.array([1.2 * t_s, 0.0, 1.0]))
    report = ingest([path], tmp_path / "ds", IngestConfig(pose_only=True))
    (r,) = report.recordings
    assert r.status == "done", r.reason
    assert r.dropped.short_stretch == 4
    assert r.dropped.short_stretch_s == lone_s[-1] - lone_s[0]
    assert (r.segments, r.gaps, r.tracks) == (2, 1, 1)  # not 5 gaps: 4 of them hold lost ones
    assert r.frames == 21 + 21
    # a fast stream that lost a few samples is counted, not called slow
    assert not any("slower than the grid" in w for w in r.warnings)
    assert "42 frames in 2 segments (1 track, 1 gap: pauses over max_gap_s)" in report.summary()


def test_static_pose_on_a_recording_with_poses_says_what_went_unused(
    tiny_mcap: Path, tmp_path: Path
) -> None:
    with open_recording(tiny_mcap) as rec:
        (odom,) = [t for t in rec.topics() if t.msgtype == "nav_msgs/msg/Odometry"]
    r = ingest([tiny_mcap], tmp_path / "still", IngestConfig(static_pose=True)).recordings[0]
    assert r.status == "done", r.reason
    told = [w for w in r.warnings if "--static-pose" in w and "unused" in w]
    assert len(told) == 1 and f"{odom.name} ({odom.count} messages)" in told[0]
    assert not any("never moves" in w for w in r.warnings)  # still is what was asked
    moving = ingest([tiny_mcap], tmp_path / "moving").recordings[0]
    assert not any("unused" in w for w in moving.warnings)


def test_a_skipped_rerun_reports_what_the_dataset_holds(tiny_mcap: Path, tmp_path: Path) -> None:
    first = ingest([tiny_mcap], tmp_path / "ds")
    (done,) = first.recordings
    second = ingest([tiny_mcap], tmp_path / "ds")
    (skipped,) = second.recordings
    assert skipped.status == "skipped"
    assert (skipped.frames, skipped.keyframes, skipped.segments, skipped.gaps) == (
        done.frames,
        done.keyframes,
        done.segments,
        done.gaps,
    )
    assert skipped.tracks == done.tracks == 1
    t = second.totals()
    assert (t["skipped_frames"], t["skipped_keyframes"]) == (done.frames, done.keyframes)
    text = second.summary()
    assert "frames: 0" not in text and "0 frames" not in text
    assert (
        f"already in the dataset (not read again): {done.frames} frames in 1 segment "
        f"(1 track, no gaps), {done.keyframes} keyframes"
    ) in text


def test_moved_keyframes_are_not_called_left_out(tmp_path: Path) -> None:
    src = real("sevenscenes_redkitchen")
    report = ingest([src], tmp_path / "ds", IngestConfig(world_up="-y"))
    (r,) = report.recordings
    assert r.status == "done", r.reason
    moved = r.dropped.keyframe_without_images
    assert moved > 0 and r.dropped.total() == 0
    text = report.summary()
    assert f"{moved} keyframes moved to the next frame with images" in text
    assert "left out" not in text


def test_summary_of_several_recordings_adds_up() -> None:
    """Segments are tracks plus gaps, summed over recordings; a multi-track file counts its
    tracks; messages left out are listed by kind, moved keyframes apart from them."""
    one = RecordingReport("a.mcap", "a", "done", frames=100, keyframes=3, segments=3, gaps=2)
    one.tracks = 1
    one.dropped = DropCounts(duplicate=2, short_stretch=5, short_stretch_s=1.5)
    many = RecordingReport("b.txt", "b", "done", frames=50, segments=7, gaps=1, tracks=6)
    gone = RecordingReport("c.bag", "c", "failed", "c.bag: no pose topic")
    text = IngestReport("ds", [one, many, gone]).summary().splitlines()
    assert text[0] == "recordings: 2 done, 0 skipped (already done), 1 failed"
    assert text[1] == (
        "written: 150 frames in 10 segments (7 tracks, 3 gaps: pauses over max_gap_s), "
        "3 keyframes; dropped messages: 7"
    )
    assert text[2] == (
        "  a: left out: 2 duplicate, 5 pose sample(s) (1.5 s) in stretches between gaps too "
        "short to make a frame"
    )
    assert text[-1] == "  FAILED c.bag: c.bag: no pose topic"
    nothing = IngestReport("ds", [gone]).summary().splitlines()
    assert nothing[1] == "written: nothing"
