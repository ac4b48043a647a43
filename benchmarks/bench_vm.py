"""Visual-memory speed: panoramas per second from a 5 s window of 848x480 keyframes, by stage,
and the whole egonav-build-vm (geometric segmenter) on a 60 s recording, as x real time.

Uses the ingest benchmark's recording (bench_out/walk_848x480_60s_a.mcap; run
benchmarks/bench_ingest.py first, or pass --recording). Targets: 400 panoramas/s on one core;
the whole build at least 10x real time.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recording", type=Path, default=ROOT / "bench_out/walk_848x480_60s_a.mcap")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    import pyarrow.parquet as pq

    from egonav_data import ingest
    from egonav_data.build_vm import VmConfig, _keyframe_at, build_vm
    from egonav_data.geometry import ego_frame, invert
    from egonav_data.panorama import render_panorama
    from egonav_data.pointcloud import PointCloud, backproject, voxel_downsample
    from egonav_data.semantics import GeometricSegmenter

    ds = ROOT / "bench_out/vm_ds"
    shutil.rmtree(ds, ignore_errors=True)
    assert ingest([args.recording], ds).ok
    rid = args.recording.stem
    kf = pq.read_table(ds / f"keyframes/recording_id={rid}/part-0.parquet")
    seg = GeometricSegmenter()
    # a 5 s window: the keyframes of the middle 5 s
    t = np.array(kf.column("t_ns").to_pylist())
    mid = t[len(t) // 2]
    window = [i for i in range(kf.num_rows) if mid - 5e9 < t[i] <= mid]
    stages: dict[str, list[float]] = {"decode": [], "segment": [], "backproject": [], "voxel": []}
    clouds = []
    for i in window:
        a = time.perf_counter()
        k = _keyframe_at(kf, i)
        b = time.perf_counter()
        labels = seg(k)
        c = time.perf_counter()
        stride = max(1, round(k.camera.width / 424))
        cloud = backproject(k.depth_m, k.camera, k.t_world_camera, k.rgb, labels, 10.0, stride)
        d = time.perf_counter()
        clouds.append(voxel_downsample(cloud, 0.05))
        e = time.perf_counter()
        for name, dt in zip(stages, (b - a, c - b, d - c, e - d), strict=True):
            stages[name].append(dt)
    union = PointCloud.concat(clouds)
    pos = union.points_m.mean(axis=0)
    t_ew = invert(ego_frame(pos, np.array([0.0, 0.0, 0.0, 1.0])))
    times = []
    for _ in range(50):
        a = time.perf_counter()
        pts = union.points_m @ t_ew[:3, :3].T + t_ew[:3, 3]
        near = np.einsum("ij,ij->i", pts, pts) <= 100.0
        render_panorama(pts[near], union.rgb[near], union.classes[near])
        times.append(time.perf_counter() - a)
    per_pano = statistics.median(times)
    shutil.rmtree(ds / "vm", ignore_errors=True)
    a = time.perf_counter()
    report = build_vm(ds, VmConfig(segmenter="geometric"), force=True)
    whole = time.perf_counter() - a
    frames = report.recordings[0].panoramas
    result = {
        "window_keyframes": len(window),
        "points_after_voxel": len(union),
        "panoramas_per_s": 1.0 / per_pano,
        "per_keyframe_ms": {k: 1000 * statistics.median(v) for k, v in stages.items()},
        "build_vm_s": whole,
        "recording_s": frames / 20.0,
        "x_real_time": frames / 20.0 / whole,
    }
    print(json.dumps(result, indent=2))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
