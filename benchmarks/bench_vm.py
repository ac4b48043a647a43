"""Visual-memory speed on one core: panoramas per second from a 5 s window of 848x480
keyframes, by stage, the share of a full render's pixels (every valid depth pixel) that the
thinned window fills with the same depth code within one, and the whole egonav-build-vm
(geometric segmenter) on a 60 s recording, as x real time.

Uses the ingest benchmark's recording (bench_out/walk_848x480_60s_a.mcap; run
benchmarks/bench_ingest.py first, or pass --recording). Targets: at least 400 panoramas/s
on one core; the whole build at least 10x real time on one core. The process pins itself to
one CPU (--cores to change); figures are medians.

    .venv/bin/python benchmarks/bench_vm.py [--repeats 3] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recording", type=Path, default=ROOT / "bench_out/walk_848x480_60s_a.mcap")
    ap.add_argument("--cores", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3, help="whole builds to take the median of")
    ap.add_argument(
        "--workers",
        type=int,
        default=1,
        help="build-vm workers for the whole builds (2 or more split the recording into ranges)",
    )
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[: args.cores])
    import cv2
    import pyarrow.parquet as pq
    import torch

    cv2.setNumThreads(args.cores)
    torch.set_num_threads(args.cores)

    from egonav_data import ingest, load_frames
    from egonav_data.geometry import ego_frame, invert
    from egonav_data.pipeline.build_vm import VmConfig, _keyframe_at, _lift_range, build_vm
    from egonav_data.stages.memory import KeyframeWindow
    from egonav_data.stages.panorama import RenderCloud, Renderer, _folded
    from egonav_data.stages.pointcloud import Thinning, backproject, distance_to_box
    from egonav_data.stages.semantics import GeometricSegmenter

    ds = ROOT / "bench_out/vm_ds"
    rid = args.recording.stem
    if not (ds / "keyframes" / f"recording_id={rid}").exists():
        shutil.rmtree(ds, ignore_errors=True)
        assert ingest([args.recording], ds).ok
    kf = pq.read_table(ds / f"keyframes/recording_id={rid}/part-0.parquet")
    frames = load_frames(ds)
    seg = GeometricSegmenter()
    # a 5 s window: the keyframes of the 5 s before the middle frame
    t = np.asarray(kf.column("t_ns").to_pylist())
    f_t = frames["t_ns"]
    mid = len(f_t) // 2
    t_mid = int(f_t[mid])
    window_kf = [i for i in range(kf.num_rows) if t_mid - 5e9 < t[i] <= t_mid]
    origin = np.asarray(kf.column("T_world_camera")[0].as_py())[[3, 7, 11]]
    cfg = VmConfig(segmenter="geometric")
    memory = KeyframeWindow(5.0, 32, Thinning(cfg.cell_deg, cfg.voxel_m, tuple(origin)))
    stages: dict[str, list[float]] = {"decode": [], "segment": [], "backproject": [], "thin": []}
    raw_points = 0
    every_point = []  # the window's keyframes, every valid pixel: the full render's points
    for i in window_kf:
        a = time.perf_counter()
        k = _keyframe_at(kf, i)
        b = time.perf_counter()
        labels = seg(k)
        c = time.perf_counter()
        span = (0, len(f_t))
        depth_m, lo, hi = _lift_range(k, f_t, frames["position_m"], span, 5_000_000_000, 10.0)
        cloud = backproject(k.depth_m, k.camera, k.t_world_camera, k.rgb, labels, depth_m)
        d = time.perf_counter()
        near = distance_to_box(cloud.points_m, lo, hi)
        kept = memory.add(k.index, k.t_ns, cloud.take(near <= 10.0), near[near <= 10.0])
        every_point.append(backproject(k.depth_m, k.camera, k.t_world_camera).points_m)
        e = time.perf_counter()
        raw_points += len(kept)
        for name, dt in zip(stages, (b - a, c - b, d - c, e - d), strict=True):
            stages[name].append(dt)
    a = time.perf_counter()
    cloud_w, _ = memory.at(t_mid)
    window_s = time.perf_counter() - a
    # the 100 frames (5 s) around the middle, each from its own pose, rendered 3 times
    renderer = Renderer()
    poses = [
        invert(ego_frame(frames["position_m"][j], frames["orientation_xyzw"][j]))
        for j in range(mid - 50, mid + 50)
    ]
    times, pixel_times = [], []
    for _ in range(3):
        for t_ew in poses:
            a = time.perf_counter()
            renderer.render(cloud_w, t_ew, 10.0, fill=cfg.fill_holes)
            times.append(time.perf_counter() - a)
    lin = np.empty(renderer.block, np.int64)
    d2 = np.empty(renderer.block, np.float32)
    for t_ew in poses:  # the per-point geometry alone: transform, column, row, range
        a = time.perf_counter()
        t_off = _folded(cloud_w.origin_m, t_ew)
        for s in range(0, len(cloud_w), renderer.block):
            e = min(len(cloud_w), s + renderer.block)
            renderer._pixels(cloud_w.xyz[:, s:e], t_off, 10.0, lin[: e - s], d2[: e - s])
        pixel_times.append(time.perf_counter() - a)
    # fill share: of the pixels a render of every valid depth pixel fills, those the
    # thinned window fills with the same depth code within one (|dD| <= 1)
    full = RenderCloud.from_arrays(np.concatenate(every_point), origin_m=origin)
    full_renderer, same, filled, ours, extra = Renderer(), 0, 0, 0, 0
    for t_ew in poses[::5]:
        want = full_renderer.render(full, t_ew, 10.0)[3].astype(int)
        got = renderer.render(cloud_w, t_ew, 10.0, fill=cfg.fill_holes)[3].astype(int)
        filled += int(np.count_nonzero(want != 255))
        ours += int(np.count_nonzero(got != 255))
        extra += int(np.count_nonzero((want == 255) & (got != 255)))
        same += int(np.count_nonzero((want != 255) & (got != 255) & (abs(got - want) <= 1)))
    per_pano = statistics.median(times)
    per_pixels = statistics.median(pixel_times)
    builds, stage_s = [], []
    for _ in range(args.repeats):
        shutil.rmtree(ds / "vm", ignore_errors=True)
        a = time.perf_counter()
        report = build_vm(ds, cfg, force=True, workers=args.workers)
        builds.append(time.perf_counter() - a)
        assert report.ok, report.summary()
        stage_s.append(report.recordings[0].stages)
    whole = statistics.median(builds)
    n_frames = report.recordings[0].panoramas
    duration = (int(f_t[-1]) - int(f_t[0])) / 1e9 + 0.05
    result = {
        "cores": args.cores,
        "workers": args.workers,
        "window_keyframes": len(window_kf),
        "points_per_keyframe_after_thinning": raw_points / max(len(window_kf), 1),
        "points_in_window": len(cloud_w),
        "points_in_window_every_pixel": len(full),
        "fill_share_vs_full_render": same / max(filled, 1),
        "filled_where_full_render_is_empty": extra / max(ours, 1),
        "panoramas_per_s": 1.0 / per_pano,
        "per_panorama_ms": {
            "geometry": 1000 * per_pixels,
            "zbuffer_and_fill": 1000 * (per_pano - per_pixels),
            "total": 1000 * per_pano,
        },
        "window_rebuild_ms": 1000 * window_s,
        "per_keyframe_ms": {k: 1000 * statistics.median(v) for k, v in stages.items()},
        "build_vm_s": whole,
        "build_vm_runs_s": builds,
        "build_stages_s": {k: statistics.median(s[k] for s in stage_s) for k in stage_s[0]},
        "keyframes": kf.num_rows,
        "panoramas": n_frames,
        "recording_s": duration,
        "x_real_time": duration / whole,
    }
    print(json.dumps(result, indent=2))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
