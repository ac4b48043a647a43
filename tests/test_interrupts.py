"""Interrupts: Ctrl-C (SIGINT) and a scheduler's SIGTERM stop egonav-ingest and egonav-build-vm,
workers included, within 2 s, with exit 130, the resume hint once and no temporary left; a
re-run finishes the job as an uninterrupted run would have. Real processes, real signals."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from egonav_cli.build_vm import main as build_main
from egonav_cli.common import RESUME_HINT
from egonav_cli.ingest import main as ingest_main

from egonav_data import load_panoramas
from egonav_data.errors import ConfigError
from egonav_data.pipeline.build_vm import VmConfig, build_vm
from egonav_data.pipeline.ingest import ingest
from egonav_data.pipeline.parallel import WorkerDied, map_in_processes
from egonav_data.store import TMP_PREFIX, Dataset
from egonav_data.synth import SynthConfig, write_synthetic_recording

from .rigs import children

ROOT = Path(__file__).resolve().parents[1]
SMALL = SynthConfig(duration_s=3.0, width=96, height=64, rgbd_hz=10.0, pose_hz=100.0)
IDS = ["walk0", "walk1", "walk2", "walk3"]
HELD = "walk1"
STOP_S = 2.0
"""Every worker must be gone this long after the signal."""
EXIT_S = 15.0
"""The command must have exited this long after the signal: the interpreter's own exit (the
teardown of pyarrow, OpenCV, ...) takes 0.3 s on an idle machine, 5 s on a loaded one."""

# A command (argv: ingest|build_vm HELD ARGS...), optionally with the rename of one
# recording's frames table held for a minute: a signal then lands while that recording's
# temporary is on disk. HELD "-" holds nothing.
CLI = r"""
import os, sys, time
from pathlib import Path

command, held = sys.argv[1], sys.argv[2]
del sys.argv[1:3]
real_replace = os.replace

def replace(src, dst, *args, **kwargs):
    d = Path(dst)
    if d.parent.name == f"recording_id={held}" and d.parent.parent.name == "frames":
        time.sleep(60)
    return real_replace(src, dst, *args, **kwargs)

os.replace = replace
if command == "ingest":
    from egonav_cli.ingest import main
else:
    from egonav_cli.build_vm import main
main(prog_name="egonav-" + command.replace("_", "-"))
"""


# --------------------------------------------------------------------------- processes
def workers_of(pid: int) -> list[int]:
    """The worker processes under `pid`: its children, but for multiprocessing's helpers (the
    resource tracker of spawn and forkserver, and the forkserver, whose children they are)."""
    out = []
    for child in children(pid):
        try:
            cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
        except OSError:
            continue
        if b"forkserver" in cmdline:
            out += children(child)
        elif b"resource_tracker" not in cmdline:
            out.append(child)
    return out


def running(pid: int) -> bool:
    """Whether a process exists and is not a zombie."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return False
    return fields[0] != "Z"


def temporaries(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob(f"{TMP_PREFIX}*"))


@dataclasses.dataclass
class Stopped:
    returncode: int
    stderr: str
    workers: int
    workers_gone_s: float
    exited_s: float


def interrupt(
    args: list[str],
    sig: signal.Signals,
    to_group: bool,
    started: tuple[Path, str],
    held: str,
    start_method: str = "fork",
) -> Stopped:
    """Run a command (`args`: its name, then its arguments; `held`: the recording whose
    frames rename is held, or "-"; a hold needs forked workers), send `sig` once `started`
    (a folder and a glob in it, e.g. of a temporary) shows, and time what follows."""
    root, pattern = started
    proc = subprocess.Popen(
        [sys.executable, "-c", CLI, args[0], held, *args[1:]],
        cwd=ROOT,
        env={**os.environ, "EGONAV_MP_START": start_method},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a terminal's foreground job
    )
    try:
        deadline = time.monotonic() + 90
        while not list(root.glob(pattern)):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the work never started"
            time.sleep(0.002)
        workers = workers_of(proc.pid)
        t0 = time.monotonic()
        if to_group:
            os.killpg(proc.pid, sig)
        else:
            os.kill(proc.pid, sig)
        gone = None
        while time.monotonic() - t0 < 30 and (gone is None or proc.poll() is None):
            if gone is None and not any(running(w) for w in workers):
                gone = time.monotonic() - t0
            time.sleep(0.002)
        _, err = proc.communicate(timeout=30)
        exited = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert gone is not None, "workers still running 30 s after the signal"
    return Stopped(proc.returncode, err, len(workers), gone, exited)


def assert_stopped_cleanly(stopped: Stopped, prog: str, workers: int, out: Path) -> None:
    assert stopped.returncode == 130, stopped.stderr
    assert stopped.workers == workers
    assert stopped.workers_gone_s < STOP_S, stopped
    assert stopped.exited_s < EXIT_S, stopped
    assert "Traceback" not in stopped.stderr, stopped.stderr
    assert stopped.stderr.splitlines() == [f"{prog}: error: {RESUME_HINT}"]
    assert temporaries(out) == [], stopped


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def sources(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Four small synthetic walks (3 s, 96x64 RGB-D at 10 Hz)."""
    folder = tmp_path_factory.mktemp("sources")
    paths = []
    for seed, rid in enumerate(IDS):
        paths.append(folder / f"{rid}.mcap")
        write_synthetic_recording(paths[-1], dataclasses.replace(SMALL, seed=seed))
    return paths


@pytest.fixture(scope="module")
def reference(sources: list[Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An uninterrupted ingest of the sources, then an uninterrupted build of their panoramas
    (in a copy: `reference.parent / "vm"`)."""
    out = tmp_path_factory.mktemp("reference") / "ds"
    assert ingest(sources, out).ok
    shutil.copytree(out, out.parent / "vm")
    assert build_vm(out.parent / "vm", VmConfig(segmenter="groundtruth")).ok
    return out


def assert_same_frames_and_keyframes(out: Path, ref: Path) -> None:
    ds, rds = Dataset.open(out), Dataset.open(ref)
    assert ds.recording_ids() == rds.recording_ids() == IDS
    for rid in IDS:
        for table, cols in (
            ("frames", None),
            ("keyframes", ["keyframe_index", "frame_index", "t_ns", "T_world_camera",
                           "color_jpeg", "depth_png_mm", "semantic_png"]),
        ):  # fmt: skip
            got = pq.read_table(ds.table_path(table, rid), columns=cols)
            want = pq.read_table(rds.table_path(table, rid), columns=cols)
            assert got.equals(want), (rid, table)
        assert ds.marker(rid)["counts"] == rds.marker(rid)["counts"]  # type: ignore[index]
    assert temporaries(out) == []


# --------------------------------------------------------------------------- ingest
@pytest.mark.parametrize(
    ("sig", "to_group", "workers"),
    [
        (signal.SIGINT, True, 2),  # Ctrl-C in a terminal: the whole process group
        (signal.SIGTERM, False, 2),  # kill, or a scheduler signalling the command alone
        (signal.SIGINT, True, 1),  # Ctrl-C, one worker: the command itself unwinds
        (signal.SIGTERM, True, 1),  # Slurm: every process of the step; one worker
    ],
)
def test_interrupted_ingest_stops_cleanly_and_a_rerun_finishes(
    sig: signal.Signals,
    to_group: bool,
    workers: int,
    sources: list[Path],
    reference: Path,
    tmp_path: Path,
) -> None:
    out = tmp_path / "ds"
    args = ["ingest", *map(str, sources), "-o", str(out), "-q", "--workers", str(workers)]
    held = (out, f"frames/recording_id={HELD}/{TMP_PREFIX}*")  # its frames, not yet renamed
    stopped = interrupt(args, sig, to_group, held, HELD)
    assert_stopped_cleanly(stopped, "egonav-ingest", workers if workers > 1 else 0, out)
    assert HELD not in Dataset.open(out).recording_ids()
    assert not (out / "frames" / f"recording_id={HELD}" / "part-0.parquet").exists()

    again = CliRunner().invoke(ingest_main, [*map(str, sources), "-o", str(out), "-q"])
    assert again.exit_code == 0, again.output
    assert_same_frames_and_keyframes(out, reference)


@pytest.mark.parametrize("start_method", ["fork", "forkserver", "spawn"])
def test_interrupt_between_recordings_keeps_the_finished_ones(
    start_method: str, sources: list[Path], reference: Path, tmp_path: Path
) -> None:
    """No hold: SIGTERM once the first recording is done, workers mid-way in the others;
    workers forked, or started by a forkserver or spawned (their signals are set up apart)."""
    out = tmp_path / "ds"
    args = ["ingest", *map(str, sources), "-o", str(out), "-q", "--workers", "2"]
    first_done = (out, "meta/recordings/*.json")
    stopped = interrupt(args, signal.SIGTERM, False, first_done, "-", start_method)
    assert_stopped_cleanly(stopped, "egonav-ingest", 2, out)
    done = Dataset.open(out).recording_ids()
    assert 1 <= len(done) < len(IDS)  # it stopped: the rest was not ingested after the signal
    report = tmp_path / "report.json"
    again = CliRunner().invoke(
        ingest_main, [*map(str, sources), "-o", str(out), "-q", "--report", str(report)]
    )
    assert again.exit_code == 0, again.output
    status = {r["recording_id"]: r["status"] for r in json.loads(report.read_text())["recordings"]}
    assert status == {rid: "skipped" if rid in done else "done" for rid in IDS}
    assert_same_frames_and_keyframes(out, reference)


# --------------------------------------------------------------------------- build-vm
@pytest.mark.parametrize(
    ("sig", "to_group", "workers"), [(signal.SIGINT, True, 2), (signal.SIGTERM, False, 1)]
)
def test_interrupted_build_vm_stops_cleanly_and_a_rerun_finishes(
    sig: signal.Signals, to_group: bool, workers: int, reference: Path, tmp_path: Path
) -> None:
    out = tmp_path / "ds"
    shutil.copytree(reference, out)
    args = ["build_vm", str(out), "--segmenter", "groundtruth", "-q", "--workers", str(workers)]
    # the signal lands while a panorama table is being written
    stopped = interrupt(args, sig, to_group, (out, f"vm/*/{TMP_PREFIX}*"), "-")
    assert_stopped_cleanly(stopped, "egonav-build-vm", workers if workers > 1 else 0, out)
    built = [rid for rid in IDS if "vm" in (Dataset.open(out).marker(rid) or {})]
    assert len(built) < len(IDS)

    again = CliRunner().invoke(build_main, [str(out), "--segmenter", "groundtruth", "-q"])
    assert again.exit_code == 0, again.output
    want = reference.parent / "vm"
    for rid in IDS:
        np.testing.assert_array_equal(load_panoramas(out, rid), load_panoramas(want, rid))
    assert_same_frames_and_keyframes(out, want)


# --------------------------------------------------------------------------- the pool
def _square_or_die(x: int) -> int:
    if x == 2:
        os.kill(os.getpid(), signal.SIGKILL)  # as the out-of-memory killer would
    if x == 3:
        raise ValueError("three is bad")
    return x * x


def test_a_dead_worker_fails_its_call_alone() -> None:
    """A worker killed in one call fails that call only: the others, before and after it,
    finish in the other worker and in the one started in its place."""
    got = map_in_processes(
        _square_or_die,
        [(x,) for x in range(7)],
        2,
        "tests.test_interrupts",
        lambda k, exc: f"{k}: {type(exc).__name__}: {exc}",
    )
    assert got[:2] == [0, 1] and got[4:] == [16, 25, 36]
    assert isinstance(got[2], str) and got[2].startswith(f"2: {WorkerDied.__name__}")
    assert "SIGKILL" in got[2]
    assert got[3] == "3: ValueError: three is bad"


def _blas_threads(_: int) -> int:
    from threadpoolctl import threadpool_info

    return min(p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas")


@pytest.mark.parametrize("start", ["fork", "forkserver"])
def test_each_worker_holds_numpys_blas_to_its_share_of_the_cores(
    start: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Two workers on 2 cores: one BLAS thread each (left at both cores, their spinning
    threads took the other worker's core: two synthetic walks side by side ran 2x slower);
    one worker alone keeps every core; the caller's own BLAS is untouched."""
    from egonav_data import cores_a_worker

    monkeypatch.setenv("EGONAV_MP_START", start)
    before = _blas_threads(0)
    cores = os.cpu_count() or 1
    two = map_in_processes(_blas_threads, [(0,), (1,)], 2, "tests.test_interrupts", _raise)
    assert two == [cores_a_worker(2)] * 2 == [max(1, cores // 2)] * 2
    one = map_in_processes(_blas_threads, [(0,)], 2, "tests.test_interrupts", _raise)
    assert one == [cores]  # one call: one worker, with every core
    assert _blas_threads(0) == before


def _raise(k: int, exc: BaseException) -> int:
    raise exc


def _timed(k: int, sleep_s: float) -> tuple[int, float, float]:
    if sleep_s < 0:
        raise ValueError(f"call {k} fails")
    start = time.monotonic()
    time.sleep(sleep_s)
    return k, start, time.monotonic()


def test_a_call_waits_for_the_calls_it_is_after_and_the_rest_go_on() -> None:
    """Two workers: call 2 waits for call 0 (slow) while call 1 runs beside call 0, and the
    worker left without a ready call idles instead of taking call 2 early or ending."""
    got = map_in_processes(
        _timed,
        [(0, 1.0), (1, 0.05), (2, 0.05), (3, 0.05)],
        2,
        "tests.test_interrupts",
        _raise,
        after=[[], [], [0], [2]],
    )
    by = {k: (start, end) for k, start, end in got}
    assert by[1][0] < by[0][1]  # call 1 beside call 0
    assert by[2][0] >= by[0][1]  # call 2 only after call 0 returned
    assert by[3][0] >= by[2][1]


def test_calls_after_a_failed_one_fail_unrun_and_the_others_finish() -> None:
    got = map_in_processes(
        _timed,
        [(0, -1.0), (1, 0.0), (2, 0.0), (3, 0.0)],
        2,
        "tests.test_interrupts",
        lambda k, exc: f"{k}: {type(exc).__name__}: {exc}",
        after=[[], [0], [1], []],
    )
    assert got[0] == "0: ValueError: call 0 fails"
    assert got[1] == "1: PrerequisiteFailed: not run: call 0, which it waits for, failed"
    assert got[2] == "2: PrerequisiteFailed: not run: call 1, which it waits for, failed"
    assert isinstance(got[3], tuple) and got[3][0] == 3


@pytest.mark.parametrize("after", [[[], [1]], [[], [5]], [[]]])
def test_after_must_name_earlier_calls_one_list_a_call(after: list[list[int]]) -> None:
    with pytest.raises(ConfigError, match="call 1 waits for|prerequisites for 2 calls"):
        map_in_processes(
            _timed, [(0, 0.0), (1, 0.0)], 2, "tests.test_interrupts", _raise, after=after
        )
