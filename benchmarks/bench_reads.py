"""Panorama reads on one core: sequential (a VAE epoch, latent caching) and random by frame.

Makes (or reuses) a synthetic dataset with its visual memory in bench_out/reads/, then reads
every panorama with `DatasetReader.iter_panoramas` (and touches each one's bytes, so that a
lazy reader cannot win), and random frames with `DatasetReader.panorama`. Target: at least
1,000 panoramas/s sequentially on one core. Figures are medians of --repeats passes; the
process pins itself to one CPU.

    .venv/bin/python benchmarks/bench_reads.py [--duration 60] [--repeats 5] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _dataset(folder: Path, duration_s: float) -> Path:
    from egonav_data import ingest
    from egonav_data.pipeline.build_vm import VmConfig, build_vm
    from egonav_data.synth import SynthConfig, write_synthetic_recording

    ds = folder / f"ds_{duration_s:g}s"
    if (ds / "vm").is_dir():
        return ds
    folder.mkdir(parents=True, exist_ok=True)
    rec = folder / f"walk_{duration_s:g}s.mcap"
    if not rec.exists():
        write_synthetic_recording(rec, SynthConfig(duration_s=duration_s, width=424, height=240))
    assert ingest([rec], ds).ok
    assert build_vm(ds, VmConfig(segmenter="groundtruth")).ok
    return ds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of synthetic walk")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--random", type=int, default=300, help="random single-frame reads a pass")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:1])
    import pyarrow as pa

    pa.set_cpu_count(1)
    pa.set_io_thread_count(1)
    from egonav_data import DatasetReader

    ds = _dataset(ROOT / "bench_out/reads", args.duration)
    rid = DatasetReader(ds).recordings()[0]
    n = len(DatasetReader(ds).frames(rid)["t_ns"])
    seq, rnd = [], []
    rng = np.random.default_rng(0)
    for _ in range(args.repeats):
        reader = DatasetReader(ds)  # cold: opens the file and checks it against the frames
        t0 = time.perf_counter()
        count, checksum = 0, 0
        for _, fi, panos in reader.iter_panoramas([rid]):
            count += len(fi)
            checksum += int(panos[:, 3, 90, ::45].sum())  # touch every panorama
        seq.append(count / (time.perf_counter() - t0))
        assert count == n, (count, n)
        picks = rng.integers(0, n, args.random)
        t0 = time.perf_counter()
        for f in picks:
            reader.panorama(rid, int(f))
        rnd.append(args.random / (time.perf_counter() - t0))
    out = {
        "panoramas": n,
        "sequential_panoramas_per_s": round(statistics.median(seq), 1),
        "random_panoramas_per_s": round(statistics.median(rnd), 1),
        "target_sequential": 1000,
    }
    print(
        f"{n} panoramas: sequential {out['sequential_panoramas_per_s']:.0f}/s "
        f"(target 1000), random single frames {out['random_panoramas_per_s']:.0f}/s, one core, "
        f"median of {args.repeats}"
    )
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
