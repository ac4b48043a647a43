"""Multi-track recordings (ETH/UCY): frames sorted by time within a track, every track its own
segments (ids unique in the recording), `track_id` set and named in the marker."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from egonav_data import Dataset, ingest, load_frames

STEP_S = 0.4  # ten video frames at 25 fps


def _track_file(path: Path) -> Path:
    rows: list[tuple[int, int, float, float]] = []
    for f in range(0, 210, 10):  # ped 4 walks along x
        rows.append((f, 4, 0.05 * f, 1.0))
    for f in [*range(50, 160, 10), *range(400, 510, 10)]:  # ped 2 leaves and comes back
        rows.append((f, 2, 3.0, 0.04 * f))
    rows.append((101, 9, 5.0, 5.0))  # ped 9 seen once, off the grid: no frame
    for f in range(30, 130, 10):  # ped 11, with one row twice
        rows.append((f, 11, -0.03 * f, 2.0))
    rows.append((60, 11, -1.8, 2.0))
    order = np.random.default_rng(3).permutation(len(rows))  # rows in no order at all
    path.write_text("".join("{}\t{}\t{:.3f}\t{:.3f}\n".format(*rows[i]) for i in order))
    return path


def test_tracks_are_sorted_segmented_and_named(tmp_path: Path) -> None:
    src = _track_file(tmp_path / "crowd.txt")
    rec = ingest([src], tmp_path / "ds").recordings[0]
    assert rec.status == "done", rec.reason
    assert rec.dropped.duplicate == 1
    f = load_frames(tmp_path / "ds")
    n = len(f["t_ns"])
    assert np.array_equal(f["frame_index"], np.arange(n))
    tracks, seg = f["track_id"], f["segment_id"]
    # each track's frames lie together, in time order, on the 20 Hz grid
    starts = np.flatnonzero(np.r_[True, tracks[1:] != tracks[:-1]])
    assert len(starts) == len(np.unique(tracks)) == 3  # ped 9 made no frame
    for tid in np.unique(tracks):
        t = f["t_ns"][tracks == tid]
        assert np.all(np.diff(t) > 0)
    # segments: never shared between tracks, numbered 0.. in frame order
    for s in np.unique(seg):
        assert len(np.unique(tracks[seg == s])) == 1
    assert np.array_equal(np.unique(seg), np.arange(len(np.unique(seg))))
    assert np.all(np.diff(seg) >= 0)
    assert rec.segments == len(np.unique(seg)) == 4  # ped 2's absence ends a segment
    # the marker names each track: track_id k is topic track_topics[k]
    marker = Dataset.open(tmp_path / "ds").marker(rec.recording_id)
    assert marker is not None
    names = marker["track_topics"]
    assert sorted(names) == ["/ped/11", "/ped/2", "/ped/4", "/ped/9"]
    ped2 = tracks == names.index("/ped/2")
    assert len(np.unique(seg[ped2])) == 2
    # positions where annotated: ped 4 at frame 100 (4 s) is at x = 5 m
    ped4 = tracks == names.index("/ped/4")
    t4 = round(100 / 25 * 1e9)
    i = int(np.flatnonzero(ped4 & (f["t_ns"] == t4))[0])
    assert f["position_m"][i, 0] == 5.0
