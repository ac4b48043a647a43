"""Small recordings the tests write by hand, through our writers: the rig they share (an
odometry source, a camera on base_link with its /tf_static), and an ingested walk."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from egonav_data.recording.writers import RecordingWriter

T0 = 1_700_000_000_000_000_000
"""A start time in ns (2023-11-14) that no stamp arithmetic wraps."""
OPT = np.array([-0.5, 0.5, -0.5, 0.5])
"""xyzw of an optical camera frame looking along +x of base_link."""
IDENT = np.array([0.0, 0.0, 0.0, 1.0])


@contextmanager
def camera_rig(path: Path, fmt: str = "mcap", t0: int = T0) -> Iterator[RecordingWriter]:
    """A recording writer whose /tf_static already puts the camera `cam` on base_link."""
    with RecordingWriter(path, fmt) as w:
        m = w.msgs
        w.add(
            "/tf_static",
            "tf2_msgs/msg/TFMessage",
            t0,
            m.tf(t0, [("base_link", "cam", np.zeros(3), OPT)]),
        )
        yield w


def add_odom(
    w: RecordingWriter, t_ns: int, position_m: np.ndarray, orientation_xyzw: np.ndarray = IDENT
) -> None:
    """One nav_msgs/Odometry of base_link in odom on /odom, at rest."""
    m = w.msgs
    w.add(
        "/odom",
        "nav_msgs/msg/Odometry",
        t_ns,
        m.odometry(t_ns, "odom", "base_link", np.asarray(position_m, float),
                   np.asarray(orientation_xyzw, float), np.zeros(3), np.zeros(3)),
    )  # fmt: skip


def ingested_walk(folder: Path, name: str = "walk", **synth: object) -> Path:
    """A synthetic walk (SynthConfig fields in `synth`) written and ingested into
    folder/ds; returns the dataset."""
    from egonav_data import ingest
    from egonav_data.synth import SynthConfig, write_synthetic_recording

    rec = folder / f"{name}.mcap"
    write_synthetic_recording(rec, SynthConfig(**synth))  # type: ignore[arg-type]
    report = ingest([rec], folder / "ds")
    assert report.ok, report.summary()
    return folder / "ds"


def children(pid: int) -> list[int]:
    """The process ids of `pid`'s children (psutil where installed, else /proc)."""
    try:
        import psutil
    except ImportError:
        kids = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                kids.append(int(stat.parent.name))
        return kids
    return [c.pid for c in psutil.Process(pid).children()]


def synthetic_depth_views(
    cfg: object, start: int, views: int
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """(true, noisy) depth in m of `views` camera views along `cfg`'s synthetic walk (a
    SynthConfig), every len / views poses from pose `start`: a D455 at the config's size, its
    stereo noise seeded 0."""
    from egonav_data.synth import (
        Camera,
        DepthNoise,
        Renderer,
        SensorNoise,
        make_world,
        t_body_camera,
    )
    from egonav_data.synth.recording import body_rotations

    world, walk = make_world(cfg)  # type: ignore[arg-type]
    cam = Camera.d455(cfg.width, cfg.height)  # type: ignore[attr-defined]
    renderer = Renderer(world, cam)
    noise = SensorNoise(np.random.default_rng(0), cam, DepthNoise())
    rot = body_rotations(walk)
    for i in range(start, walk.t_s.size, walk.t_s.size // views):
        t_wb = np.eye(4)
        t_wb[:3, :3] = rot[i].as_matrix()
        t_wb[:3, 3] = walk.position_m[i]
        true = renderer.render(t_wb @ t_body_camera()).depth_m
        yield true, noise.depth(true)
