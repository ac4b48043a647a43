"""Segmenter quality and speed: per-class IoU against the synthetic ground truth, and the time
a keyframe takes, for a synthetic walk (noisy depth, Canny cleanup, as ingest keeps it).

    .venv/bin/python benchmarks/bench_segmenter.py                     # 848x480, 30 s, seed 2
    .venv/bin/python benchmarks/bench_segmenter.py --size 212x120 --duration 20
    .venv/bin/python benchmarks/bench_segmenter.py --model seg.onnx --label-map map.json

IoU is over pixels with valid depth, summed over all keyframes. The walk is written once to
bench_out/ and reused.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="848x480")
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--segmenter", default="geometric")
    ap.add_argument("--model", type=Path, help="model file for --segmenter torchscript/onnx")
    ap.add_argument("--label-map", type=Path, help="label map for --model")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    import pyarrow.parquet as pq

    from egonav_data import ingest
    from egonav_data.classes import CLASS_NAMES
    from egonav_data.pipeline.build_vm import _keyframe_at
    from egonav_data.stages.semantics import make_segmenter
    from egonav_data.synth import SynthConfig, write_synthetic_recording

    w, h = map(int, args.size.split("x"))
    name = f"seg_{args.size}_{args.duration:g}s_seed{args.seed}"
    out = ROOT / "bench_out"
    out.mkdir(exist_ok=True)
    rec, ds = out / f"{name}.mcap", out / f"{name}_ds"
    if not rec.exists():
        cfg = SynthConfig(duration_s=args.duration, width=w, height=h, seed=args.seed)
        write_synthetic_recording(rec, cfg)
    if not (ds / "keyframes").exists():
        assert ingest([rec], ds).ok
    kf = pq.read_table(next((ds / "keyframes").glob("recording_id=*/part-0.parquet")))
    seg = make_segmenter(args.segmenter, args.model, args.label_map)
    inter, union = np.zeros(8), np.zeros(8)
    times = []
    for i in range(kf.num_rows):
        k = _keyframe_at(kf, i)
        t = time.perf_counter()
        lab = seg(k)
        times.append(time.perf_counter() - t)
        assert k.groundtruth is not None
        gt, valid = k.groundtruth, k.depth_m > 0
        for c in range(8):
            inter[c] += ((lab == c) & (gt == c) & valid).sum()
            union[c] += (((lab == c) | (gt == c)) & valid).sum()
    present = union > 0
    result = {
        "segmenter": args.segmenter,
        "size": args.size,
        "keyframes": kf.num_rows,
        "ms_per_keyframe": 1000 * statistics.median(times),
        "iou": {
            CLASS_NAMES[c]: round(float(inter[c] / union[c]), 3) for c in range(8) if present[c]
        },
    }
    print(json.dumps(result, indent=2))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
