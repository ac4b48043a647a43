"""Synthetic recording speed: a 60 s walk at 424x240 on one core (target: at most 60 s, i.e.
real time), and at 848x480 for reference. Each run in a fresh process; medians.

    .venv/bin/python benchmarks/bench_synth.py                 # 424x240 x3, 848x480 x1
    .venv/bin/python benchmarks/bench_synth.py --quick         # 10 s walks
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

RUN = """
import sys, time, resource
from egonav_data.synth import SynthConfig, write_synthetic_recording
w, h = map(int, sys.argv[2].split("x"))
cfg = SynthConfig(duration_s=float(sys.argv[3]), width=w, height=h, threads=1, seed=0)
t = time.perf_counter()
write_synthetic_recording(sys.argv[1], cfg)
print(time.perf_counter() - t, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)
"""


def run(path: Path, resolution: str, duration: float) -> tuple[float, float]:
    # taskset pins the whole process to one core: Open3D, numpy and zstd all share it
    cmd = ["taskset", "-c", "0", sys.executable, "-c", RUN, str(path), resolution, str(duration)]
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=ROOT).stdout.split()
    return float(out[0]), float(out[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    duration = 10.0 if args.quick else 60.0
    result = {"duration_s": duration}
    with tempfile.TemporaryDirectory() as tmp:
        for res, repeats in (("424x240", args.repeats), ("848x480", 1)):
            times, mems, size = [], [], 0
            for i in range(repeats):
                path = Path(tmp) / f"walk_{res}_{i}.mcap"
                t, mem = run(path, res, duration)
                times.append(t)
                mems.append(mem)
                size = path.stat().st_size
                print(f"{res} run {i + 1}: {t:.1f} s", flush=True)
            result[res] = {
                "seconds": statistics.median(times),
                "x_real_time": duration / statistics.median(times),
                "peak_rss_mib": max(mems) / 2**20,
                "bytes": size,
                "runs": repeats,
            }
    print(json.dumps(result, indent=2))
    small = result["424x240"]
    print(
        f"60 s walk at 424x240 on one core: {small['seconds']:.1f} s "  # type: ignore[index]
        f"(target <= {duration:.0f} s)"
    )
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
