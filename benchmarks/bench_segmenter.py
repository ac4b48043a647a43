"""Segmenter quality and speed: per-class IoU against the synthetic ground truth, and the time
a keyframe takes, for a synthetic walk (noisy depth, Canny cleanup, as ingest keeps it); or,
with --sevenscenes, against the hand labels of the real 7-Scenes keyframes.

    .venv/bin/python benchmarks/bench_segmenter.py                     # 848x480, 30 s, seed 2
    .venv/bin/python benchmarks/bench_segmenter.py --size 212x120 --duration 20
    .venv/bin/python benchmarks/bench_segmenter.py --model seg.onnx --label-map map.json
    .venv/bin/python benchmarks/bench_segmenter.py --sevenscenes       # real Kinect depth

IoU is over pixels with valid depth, summed over all keyframes. The walk is written once to
bench_out/ and reused. With --sevenscenes, ../shared/data/real/sevenscenes_redkitchen is
ingested with world_up -y (a Y-down source) into bench_out/ and its keyframes scored against
tests/data/labels/sevenscenes_redkitchen.json (pixels with depth, not ignored, more than 4 px
from a hand-drawn class edge), with every keyframe's class shares. Times: the median wall
time a keyframe, and its CPU time (the process's, all threads): on a shared machine the
CPU time is the steadier figure.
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
    ap.add_argument(
        "--sevenscenes", action="store_true", help="score the 7-Scenes sample's hand labels"
    )
    args = ap.parse_args()
    if args.sevenscenes:
        _report(_sevenscenes(args), args.json)
        return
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
    times, cpu = [], []
    for i in range(kf.num_rows):
        k = _keyframe_at(kf, i)
        t, c = time.perf_counter(), time.process_time()
        lab = seg(k)
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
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
        "cpu_ms_per_keyframe": 1000 * statistics.median(cpu),
        "iou": {
            CLASS_NAMES[c]: round(float(inter[c] / union[c]), 3) for c in range(8) if present[c]
        },
    }
    _report(result, args.json)


def _sevenscenes(args: argparse.Namespace) -> dict[str, object]:
    import pyarrow.parquet as pq

    from egonav_data import ingest
    from egonav_data.classes import CLASS_NAMES
    from egonav_data.config import IngestConfig
    from egonav_data.pipeline.build_vm import _keyframe_at
    from egonav_data.stages.semantics import make_segmenter
    from egonav_data.stages.semantics.hand_labels import load_polygon_labels, score_labels

    src = ROOT.parent / "shared" / "data" / "real" / "sevenscenes_redkitchen"
    labels = load_polygon_labels(ROOT / "tests" / "data" / "labels" / f"{src.name}.json")
    ds = ROOT / "bench_out" / f"{src.name}_ds"
    if not (ds / "keyframes").exists():
        assert ingest([src], ds, IngestConfig(world_up="-y")).ok
    kf = pq.read_table(next((ds / "keyframes").glob("recording_id=*/part-0.parquet")))
    seg = make_segmenter(args.segmenter, args.model, args.label_map)
    names = [f"frame-{round(t * 30 / 1e9):06d}" for t in kf.column("image_t_ns").to_pylist()]
    pred, truth, valid = [], [], []
    every, with_depth = np.zeros(8), np.zeros(8)
    times, cpu = [], []
    for i in range(kf.num_rows):
        k = _keyframe_at(kf, i)
        t, c = time.perf_counter(), time.process_time()
        lab = seg(k)
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
        every += np.bincount(lab.ravel(), minlength=8)
        with_depth += np.bincount(lab[k.depth_m > 0], minlength=8)
        if names[i] in labels:
            pred.append(lab)
            truth.append(labels[names[i]])
            valid.append(k.depth_m > 0)
    score = score_labels(pred, truth, valid)

    def shares(counts: np.ndarray) -> dict[str, float]:
        return {
            n: round(float(v), 3) for n, v in zip(CLASS_NAMES, counts / counts.sum(), strict=True)
        }

    return {
        "segmenter": args.segmenter,
        "recording": src.name,
        "keyframes": kf.num_rows,
        "labelled_keyframes": len(pred),
        "ms_per_keyframe": 1000 * statistics.median(times),
        "cpu_ms_per_keyframe": 1000 * statistics.median(cpu),
        "accuracy": round(score.accuracy, 3),
        "iou": {
            n: round(float(v), 3)
            for n, v in zip(CLASS_NAMES, score.iou, strict=True)
            if np.isfinite(v) and score.true_share[CLASS_NAMES.index(n)] > 0
        },
        "share_all_pixels": shares(every),
        "share_pixels_with_depth": shares(with_depth),
    }


def _report(result: dict[str, object], path: Path | None) -> None:
    print(json.dumps(result, indent=2))
    if path:
        path.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
