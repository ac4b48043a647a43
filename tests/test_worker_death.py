"""A batch ingest whose worker process is killed mid-job (SIGKILL, as the out-of-memory killer
sends it): that recording is reported failed with the reason, the others are ingested, and a
re-run finishes the one that failed."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from egonav_data import Dataset, ingest, load_frames
from egonav_data.synth import SynthConfig, write_synthetic_recording

from .rigs import children


def _has_open(pid: int, path: Path) -> bool:
    try:
        fds = list(Path(f"/proc/{pid}/fd").iterdir())
    except OSError:
        return False
    for fd in fds:
        try:
            if os.readlink(fd) == str(path):
                return True
        except OSError:
            continue
    return False


class _Killer(threading.Thread):
    """Watches this process's children; SIGKILLs the first one seen reading `path`."""

    def __init__(self, path: Path) -> None:
        super().__init__(daemon=True)
        self.path = path.resolve()
        self.killed: int | None = None
        self.stop = threading.Event()

    def run(self) -> None:
        me = os.getpid()
        while not self.stop.is_set() and self.killed is None:
            for child in children(me):
                if _has_open(child, self.path):
                    os.kill(child, signal.SIGKILL)
                    self.killed = child
                    return
            time.sleep(0.001)


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc (Linux)")
def test_a_worker_killed_mid_job_fails_that_recording_alone(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("EGONAV_MP_START", "fork")  # the workers are this process's children
    small = SynthConfig(duration_s=2.0, width=64, height=48, rgbd_hz=10.0, pose_hz=100.0)
    big = SynthConfig(duration_s=20.0, width=96, height=64, rgbd_hz=5.0, pose_hz=200.0, seed=3)
    doomed = tmp_path / "doomed.mcap"
    write_synthetic_recording(doomed, big)
    others = []
    for name, seed in (("a", 1), ("b", 2)):
        others.append(tmp_path / f"{name}.mcap")
        write_synthetic_recording(others[-1], SynthConfig(**{**vars(small), "seed": seed}))

    killer = _Killer(doomed)
    killer.start()
    try:
        report = ingest([doomed, *others], tmp_path / "ds", workers=2)
    finally:
        killer.stop.set()
        killer.join()
    assert killer.killed is not None, "the worker finished before it could be killed"
    by_id = {r.recording_id: r for r in report.recordings}
    assert by_id["doomed"].status == "failed"
    assert f"worker process {killer.killed} was killed by SIGKILL" in by_id["doomed"].reason
    assert by_id["a"].status == by_id["b"].status == "done"
    assert not report.ok
    ds = Dataset.open(tmp_path / "ds")
    assert ds.marker("doomed") is None and set(ds.recording_ids()) == {"a", "b"}
    frames = {rid: load_frames(tmp_path / "ds", [rid]) for rid in ("a", "b")}
    assert all(len(f["t_ns"]) == 41 for f in frames.values())  # 2 s at 20 Hz

    again = ingest([doomed, *others], tmp_path / "ds", workers=2)
    assert again.ok, again.summary()
    status = {r.recording_id: r.status for r in again.recordings}
    assert status == {"doomed": "done", "a": "skipped", "b": "skipped"}
    f = load_frames(tmp_path / "ds", ["doomed"])
    assert len(f["t_ns"]) == 401 and np.all(np.diff(f["t_ns"]) == 50_000_000)
    assert not [p for p in (tmp_path / "ds").rglob(".tmp-*")]  # the killed job's, gone
