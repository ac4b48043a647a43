"""Ingest speed against the floor, peak memory, and the speed-up of --workers 2.

The recording: 60 s of 848x480 RGB-D at 30 Hz and 200 Hz odometry, written with the mcap
writer (zstd chunks, as the Python writer makes them). The floor is the time the mcap reader
alone takes to iterate every message of that file. Figures are medians of --repeats runs, each
in a fresh process, measured in one session so that their ratios are comparable.

    .venv/bin/python benchmarks/bench_ingest.py            # full size (writes ~2 GB to bench_out/)
    .venv/bin/python benchmarks/bench_ingest.py --quick    # 10 s, 424x240: a smoke run
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

FLOOR = """
import sys, time
from mcap.reader import make_reader
t = time.perf_counter(); n = 0; size = 0
with open(sys.argv[1], "rb") as f:
    for _schema, _channel, message in make_reader(f).iter_messages():
        n += 1; size += len(message.data)
print(time.perf_counter() - t, n, size)
"""

INGEST = """
import resource, sys, time
from egonav_data import ingest
t = time.perf_counter()
report = ingest(sys.argv[3:], sys.argv[1], workers=int(sys.argv[2]))
dt = time.perf_counter() - t
assert report.ok, report.summary()
own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
print(dt, max(own, kids) * 1024, sum(r.keyframes for r in report.recordings))
"""


def run(code: str, *args: str) -> list[float]:
    out = subprocess.run(
        [sys.executable, "-c", code, *args], check=True, capture_output=True, text=True, cwd=ROOT
    ).stdout.split()
    return [float(v) for v in out]


MAKE = """
import sys
from egonav_data.synth import SynthConfig, write_synthetic_recording
w, h = map(int, sys.argv[3].split("x"))
spec = SynthConfig(duration_s=float(sys.argv[2]), width=w, height=h, rgbd_hz=30.0,
                   pose_hz=200.0, semantic=False, render_downscale=2)
write_synthetic_recording(sys.argv[1], spec)
"""


def make_recording(path: Path, duration: float, width: int, height: int) -> None:
    """In a process of its own, so that its memory does not count in the ingest figures."""
    if path.exists():
        return
    t = time.perf_counter()
    subprocess.run(
        [sys.executable, "-c", MAKE, str(path), str(duration), f"{width}x{height}"],
        check=True,
        cwd=ROOT,
    )
    print(
        f"wrote {path} ({path.stat().st_size / 1e9:.2f} GB) in {time.perf_counter() - t:.0f} s",
        flush=True,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="10 s at 424x240")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=ROOT / "bench_out")
    ap.add_argument("--json", type=Path, help="write the figures here too")
    args = ap.parse_args()
    duration, width, height = (10.0, 424, 240) if args.quick else (60.0, 848, 480)
    args.out.mkdir(parents=True, exist_ok=True)
    rec_a = args.out / f"walk_{width}x{height}_{duration:g}s_a.mcap"
    rec_b = args.out / f"walk_{width}x{height}_{duration:g}s_b.mcap"
    make_recording(rec_a, duration, width, height)
    if not rec_b.exists():
        shutil.copyfile(rec_a, rec_b)

    run(FLOOR, str(rec_a))  # warm the page cache for both files
    run(FLOOR, str(rec_b))
    floor, ingest1, mem1, ingest2x1, ingest2x2 = [], [], [], [], []
    keyframes = 0
    for i in range(args.repeats):
        f = run(FLOOR, str(rec_a))
        floor.append(f[0])
        ds = args.out / f"ds_{i}"
        shutil.rmtree(ds, ignore_errors=True)
        t, mem, keyframes_f = run(INGEST, str(ds), "1", str(rec_a))
        keyframes = int(keyframes_f)
        ingest1.append(t)
        mem1.append(mem)
        for workers, sink in ((1, ingest2x1), (2, ingest2x2)):
            shutil.rmtree(ds, ignore_errors=True)
            sink.append(run(INGEST, str(ds), str(workers), str(rec_a), str(rec_b))[0])
        shutil.rmtree(ds, ignore_errors=True)
        print(
            f"run {i + 1}: floor {f[0]:.2f} s, ingest {t:.2f} s, two recordings "
            f"{ingest2x1[-1]:.2f} s (1 worker) / {ingest2x2[-1]:.2f} s (2 workers)",
            flush=True,
        )

    med = statistics.median
    result = {
        "recording": {
            "duration_s": duration,
            "resolution": f"{width}x{height}",
            "rgbd_hz": 30,
            "pose_hz": 200,
            "bytes": rec_a.stat().st_size,
            "keyframes": keyframes,
        },
        "floor_s": med(floor),
        "ingest_1_worker_s": med(ingest1),
        "ratio_to_floor": med(ingest1) / med(floor),
        "peak_rss_mib": max(mem1) / 2**20,
        "two_recordings_1_worker_s": med(ingest2x1),
        "two_recordings_2_workers_s": med(ingest2x2),
        "workers_2_speedup": med(ingest2x1) / med(ingest2x2),
        "repeats": args.repeats,
    }
    print(json.dumps(result, indent=2))
    print(
        f"ingest / floor = {result['ratio_to_floor']:.2f} (target <= 2.0); "
        f"peak memory {result['peak_rss_mib']:.0f} MiB (target < 1024); "
        f"--workers 2 speed-up {result['workers_2_speedup']:.2f}x (target >= 1.7)"
    )
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
