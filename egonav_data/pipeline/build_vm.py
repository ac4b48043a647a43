"""Visual memory: segment the keyframes and render a panorama for every 20 Hz frame (docs/vm.md).

Per recording, in time order: each keyframe is decoded, labelled by the segmenter, every valid
depth pixel lifted to a point cloud in the world frame and thinned once, with cells that grow
with the point's least distance to the body over the frames that will show it (cell_deg of arc,
at most voxel_m); each frame takes the clouds of the keyframes of the last `window_s` (at most
`max_keyframes`) of its own track and segment, keeps the points within `max_range_m` of the
body, and renders them in its ego frame E(t) (see docs/vm.md). Only the clouds of one
window are held at a time. `vm/` is written a few rows at a time; the keyframes' table is
rewritten with `semantic_png` and `segmenter` filled; the recording's json records it last.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray
from tqdm import tqdm

from ..atomic import temporary_path
from ..errors import ConfigError, DatasetError, EgonavDataError
from ..geometry import ego_frame, invert
from ..recording.base import sha256_of
from ..stages.memory import KeyframeWindow
from ..stages.panorama import EMPTY_DEPTH, PIXELS, Renderer
from ..stages.pointcloud import Thinning, backproject, distance_to_box
from ..stages.semantics import (
    MODEL_SEGMENTERS,
    SHIPPED_MAPS,
    Keyframe,
    Segmenter,
    check_segmenter,
    label_map_text,
    make_segmenter,
)
from ..stages.semantics.geometric import OTHER
from ..stages.sync import span_ids
from ..store import (
    PANORAMA_BYTES,
    VM_SCHEMA,
    Dataset,
    atomic_path,
    column_array,
    parquet_options,
    write_json_atomic,
)
from ..store.reads import file_sha256, keyframe_from_row
from .parallel import map_in_processes

VM_BATCH = 16  # rows a row group: a random read decodes at most 16 panoramas


@dataclass(frozen=True)
class VmConfig:
    """How the visual memory is made; the defaults are the reference pipeline's (docs/vm.md)."""

    segmenter: str = "geometric"
    model: str = ""
    """The model file of the torchscript and onnx segmenters."""
    label_map: str = ""
    """Their label map: a file or a shipped name; "" is ade20k-150."""
    device: str = "cpu"
    """Where they run: cpu, cuda, cuda:1, ..."""
    window_s: float = 5.0
    max_keyframes: int = 32
    max_range_m: float = 10.0
    voxel_m: float = 0.05
    """The largest cell of the thinning (m); 0: no thinning, every valid depth pixel."""
    cell_deg: float = 0.7
    """The thinning's cell, in degrees of arc at the least distance any frame sees it from
    (a panorama pixel is 1 degree); 0: no thinning."""
    fill_holes: bool = True
    """Fill a panorama's under-sampling holes inside a surface (`panorama.fill_holes`)."""

    def __post_init__(self) -> None:
        check_segmenter(self.segmenter, self.model, self.label_map)
        if self.segmenter not in MODEL_SEGMENTERS and self.device != "cpu":
            raise ConfigError(
                f"--device {self.device} was given, but segmenter {self.segmenter!r} runs no "
                f"model (it works on the CPU); leave --device out, or use --segmenter "
                f"{' or '.join(MODEL_SEGMENTERS)} with --model"
            )
        for name in ("window_s", "max_range_m"):
            if not (0 < getattr(self, name) < math.inf):
                raise ConfigError(f"{name} must be positive and finite, got {getattr(self, name)}")
        if not (1 <= self.max_keyframes <= 1024):
            raise ConfigError(f"max_keyframes must be 1..1024, got {self.max_keyframes}")
        if not (self.voxel_m == 0 or 0.001 <= self.voxel_m <= 10):
            raise ConfigError(
                f"voxel_m must be 0 (none) or 0.001..10 m, got {self.voxel_m}; 0.05 is the default"
            )
        if not (self.cell_deg == 0 or 0.1 <= self.cell_deg <= 2):
            raise ConfigError(
                f"cell_deg must be 0 (none) or 0.1..2 degrees, got {self.cell_deg}; 0.7 is the "
                "default (finer keeps more points, coarser leaves holes)"
            )

    def key(self) -> dict[str, Any]:
        """The settings a visual memory is made with: what resuming compares. Where a model
        runs, the hashes of its file and label map stand in for their contents."""
        key = asdict(self)
        del key["device"]  # the same model gives the same classes anywhere
        if self.model:  # contents, not paths: a model moved elsewhere is the same model
            del key["model"], key["label_map"]
            key["model_sha256"] = sha256_of(Path(self.model))
            text = label_map_text(self.label_map or SHIPPED_MAPS[0])
            key["label_map_sha256"] = hashlib.sha256(text.encode()).hexdigest()
        return key


NOTHING_TO_BUILD = "nothing_to_build"
"""The status of a recording without keyframes (pose only): no visual memory to make."""


@dataclass
class VmRecordingReport:
    recording_id: str
    status: str
    """done, skipped (built before with the same settings), failed, or nothing_to_build."""
    reason: str = ""
    panoramas: int = 0
    keyframes: int = 0
    mean_points: float = 0.0
    filled: float = 0.0
    seconds: float = 0.0
    stages: dict[str, float] = field(default_factory=dict)
    """Seconds by stage: read, decode, segment, lift (back-project and voxels), window,
    render, write."""


@dataclass
class VmReport:
    dataset: str
    recordings: list[VmRecordingReport] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(r.status != "failed" for r in self.recordings)

    def summary(self) -> str:
        done = [r for r in self.recordings if r.status == "done"]
        n = sum(r.status == NOTHING_TO_BUILD for r in self.recordings)
        lines = [
            f"recordings: {len(done)} done, "
            f"{sum(r.status == 'skipped' for r in self.recordings)} skipped (already done), "
            f"{sum(r.status == 'failed' for r in self.recordings)} failed"
            + (f", {n} with nothing to build (no keyframes: pose only)" if n else ""),
            f"panoramas: {sum(r.panoramas for r in done)}  keyframes segmented: "
            f"{sum(r.keyframes for r in done)}",
        ]
        stages: dict[str, float] = {}
        for r in done:
            for k, v in r.stages.items():
                stages[k] = stages.get(k, 0.0) + v
        if stages:
            lines.append(
                f"seconds: {sum(r.seconds for r in done):.1f} ("
                + ", ".join(f"{k} {v:.1f}" for k, v in sorted(stages.items(), key=lambda x: -x[1]))
                + ")"
            )
        lines += [
            f"  FAILED {r.recording_id}: {r.reason}"
            for r in self.recordings
            if r.status == "failed"
        ]
        return "\n".join(lines)


def _keyframe_at(table: pa.Table, i: int) -> Keyframe:
    """Row `i` of a keyframes table as the segmenters' record."""
    k = keyframe_from_row(table, i)
    return Keyframe(k.index, k.t_ns, k.rgb, k.depth_m, k.camera, k.t_world_camera, k.groundtruth)


def _check(table: pa.Table, rid: str) -> None:
    if table.num_rows == 0:
        raise DatasetError(
            f"recording {rid!r} has no keyframes (a pose-only recording?); a visual memory "
            "needs keyframes: ingest a recording with colour and depth"
        )
    for name in ("fx", "fy", "cx", "cy", "width", "height"):
        col = column_array(table, name).astype(np.float64)
        bad = ~np.isfinite(col) | ((col <= 0) if name not in ("cx", "cy") else False)
        if np.any(bad):
            k = int(np.argmax(bad))
            raise DatasetError(
                f"recording {rid!r}: keyframe {k} lacks intrinsics ({name} = {col[k]}); "
                "re-ingest with intrinsics = [fx, fy, cx, cy] in the config"
            )
    poses = column_array(table, "T_world_camera")
    if not np.isfinite(poses).all():
        k = int(np.argmax(~np.isfinite(poses).all(axis=1)))
        raise DatasetError(
            f"recording {rid!r}: keyframe {k} has a non-finite T_world_camera; re-ingest the "
            "recording"
        )


def _lift_range(
    k: Keyframe,
    f_t: NDArray[np.int64],
    f_pos: NDArray[np.float64],
    span: tuple[int, int],
    window_ns: int,
    max_range_m: float,
) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """Where the frames that remember a keyframe are: those of its span (frames a..b, in time
    order) with t_k <= t < t_k + window. Returns how deep its pixels can lie and still come
    within `max_range_m` of one of them (the range plus the farthest such a body gets from
    the camera: exact by the triangle inequality, depth being at most distance), and the
    box lo, hi (3,) of their body positions, to which no point is farther than from any of
    them. Where no frame remembers it: depth 0 and the camera's position."""
    a, b = span
    lo, hi = a + np.searchsorted(f_t[a:b], [k.t_ns, k.t_ns + window_ns], side="left")
    cam = k.t_world_camera[:3, 3]
    if hi <= lo:
        return 0.0, cam.copy(), cam.copy()
    body = f_pos[lo:hi]
    reach = np.linalg.norm(body - cam, axis=1).max()
    return max_range_m + float(reach), body.min(axis=0), body.max(axis=0)


def _with_column(table: pa.Table, name: str, values: pa.Array) -> pa.Table:
    if name in table.schema.names:
        return table.set_column(table.schema.names.index(name), name, values)
    return table.append_column(name, values)


class _Laps:
    """Seconds spent by stage: each lap adds the time since the last one to its stage."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._last = time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.seconds[stage] = self.seconds.get(stage, 0.0) + now - self._last
        self._last = now


def _segment(segmenter: Segmenter, k: Keyframe) -> NDArray[np.uint8]:
    labels = np.asarray(segmenter(k))
    if labels.shape != k.depth_m.shape:
        raise EgonavDataError(
            f"segmenter {segmenter.name!r} gave labels of shape {labels.shape} for keyframe "
            f"{k.index} of {k.depth_m.shape}; it must label every pixel"
        )
    if labels.size and (labels.min() < 0 or labels.max() > OTHER):
        raise EgonavDataError(
            f"segmenter {segmenter.name!r} gave class ids {labels.min()}..{labels.max()} "
            f"for keyframe {k.index}; the classes are 0..{OTHER} (docs/vm.md, Segmenters)"
        )
    labels = labels.astype(np.uint8, copy=False)
    return labels


def _vm_writer(path: Path) -> pq.ParquetWriter:
    return pq.ParquetWriter(path, VM_SCHEMA, **parquet_options(VM_SCHEMA))


class _VmBatch:
    """The rows of up to VM_BATCH panoramas, rendered straight into one buffer that becomes
    the table's binary column without a copy."""

    def __init__(self, rid: str) -> None:
        self.rid = rid
        self.index: list[int] = []
        self.t_ns: list[int] = []
        self._data = np.empty((VM_BATCH, PANORAMA_BYTES), np.uint8)

    def __len__(self) -> int:
        return len(self.index)

    def slot(self, frame_index: int, t_ns: int) -> NDArray[np.uint8]:
        """The buffer of the next row's panorama."""
        self.index.append(frame_index)
        self.t_ns.append(t_ns)
        return self._data[len(self.index) - 1]

    def table(self) -> pa.Table:
        n = len(self.index)
        offsets = np.arange(n + 1, dtype=np.int32) * PANORAMA_BYTES
        panoramas = pa.Array.from_buffers(
            pa.binary(), n, [None, pa.py_buffer(offsets), pa.py_buffer(self._data[:n])]
        )
        table = pa.Table.from_arrays(
            [
                pa.array(self.index, pa.int32()),
                pa.array(self.t_ns, pa.int64()),
                panoramas,
            ],
            schema=VM_SCHEMA,
        )
        self.index, self.t_ns = [], []
        return table


@dataclass
class _Range:
    """What rendering a range of a recording's frames gave: the labels (PNG) of the
    keyframes whose frames lie in it, and its counts and seconds by stage."""

    labels: dict[int, bytes]
    panoramas: int
    points: int
    filled: int
    stages: dict[str, float]


def _render_range(
    ds: Dataset,
    rid: str,
    cfg: VmConfig,
    segmenter: Segmenter,
    frames_range: tuple[int, int] | None,
    vm_path: Path,
    progress: bool = False,
) -> _Range:
    """The panoramas of frames lo..hi-1 (`frames_range`; None: every frame) into the Parquet
    file `vm_path`, in frame order.

    The keyframe window starts as it stands at frame lo: the keyframes of lo's span from
    `window_s` before it on (earlier ones can no longer be in a window of these frames),
    lifted in time order as the whole build does, so that a range gives the rows the whole
    build gives for its frames. The keyframes before lo that the window needs are segmented
    here too; the labels returned are only those of the keyframes at frames lo..hi-1."""
    laps = _Laps()
    kf = pq.read_table(ds.table_path("keyframes", rid))
    _check(kf, rid)
    columns = ["t_ns", "position_m", "orientation_xyzw", "keyframe_index", "segment_id"]
    if "track_id" in pq.read_schema(ds.table_path("frames", rid)).names:
        columns.append("track_id")  # multi-track recordings
    frames = ds.read_table("frames", [rid], columns=columns)
    f_t = column_array(frames, "t_ns")
    f_pos = column_array(frames, "position_m")
    f_quat = column_array(frames, "orientation_xyzw")
    f_kf = column_array(frames, "keyframe_index")
    bad = ~(np.isfinite(f_pos).all(axis=1) & np.isfinite(f_quat).all(axis=1))
    if bad.any():
        raise DatasetError(
            f"recording {rid!r}: {int(bad.sum())} frames have non-finite poses (first: frame "
            f"{int(np.argmax(bad))}); re-ingest the recording"
        )
    f_track = column_array(frames, "track_id") if "track_id" in columns else None
    f_span = span_ids(column_array(frames, "segment_id"), f_track)
    span_start = np.searchsorted(f_span, np.arange(f_span[-1] + 2 if len(f_span) else 1))
    kf_frame = column_array(kf, "frame_index")
    origin = np.asarray(kf.column("T_world_camera")[0].as_py(), np.float64)[[3, 7, 11]]
    thinning = None
    if cfg.voxel_m > 0 and cfg.cell_deg > 0:
        thinning = Thinning(cfg.cell_deg, cfg.voxel_m, (origin[0], origin[1], origin[2]))
    window = KeyframeWindow(cfg.window_s, cfg.max_keyframes, thinning)
    window_ns = window.window_ns
    lo, hi = frames_range or (0, len(f_t))
    next_kf = 0
    if lo > 0:  # the first keyframe that a window of frame lo can hold
        a = int(span_start[f_span[lo]])
        first = a + int(np.searchsorted(f_t[a : lo + 1], f_t[lo] - window_ns, side="right"))
        next_kf = int(np.searchsorted(kf_frame, first, side="left"))
    renderer = Renderer()
    laps.lap("read")
    labels: dict[int, bytes] = {}
    n_points = n_filled = 0
    writer = _vm_writer(vm_path)
    batch = _VmBatch(rid)
    try:
        for i in tqdm(range(lo, hi), disable=not progress, desc=rid[:30], unit="pano", leave=False):
            laps.lap("write")
            while next_kf < kf.num_rows and next_kf <= f_kf[i]:
                k = _keyframe_at(kf, next_kf)
                laps.lap("decode")
                lab = _segment(segmenter, k)
                laps.lap("segment")
                if kf_frame[next_kf] >= lo:
                    encoded, png = cv2.imencode(".png", lab)
                    if not encoded:
                        raise EgonavDataError(f"keyframe {k.index}: labels cannot be encoded")
                    labels[next_kf] = png.tobytes()
                # every valid pixel, each point's band set by its least distance to the
                # bodies that will remember it; none of them sees it within range: left out
                span = int(f_span[min(max(int(kf_frame[next_kf]), 0), len(f_span) - 1)])
                bounds = (int(span_start[span]), int(span_start[span + 1]))
                depth, box_lo, box_hi = _lift_range(
                    k, f_t, f_pos, bounds, window_ns, cfg.max_range_m
                )
                cloud = backproject(k.depth_m, k.camera, k.t_world_camera, k.rgb, lab, depth)
                near = distance_to_box(cloud.points_m, box_lo, box_hi)
                seen = near <= cfg.max_range_m
                if not seen.all():
                    cloud, near = cloud.take(seen), near[seen]
                window.add(k.index, k.t_ns, cloud, near, span)
                next_kf += 1
                laps.lap("lift")
            t = int(f_t[i])
            cloud_w, _ = window.at(t, int(f_span[i]))
            laps.lap("window")
            t_ew = invert(ego_frame(f_pos[i], f_quat[i]))
            pano = renderer.render(
                cloud_w, t_ew, cfg.max_range_m, batch.slot(i, t), fill=cfg.fill_holes
            )
            laps.lap("render")
            n_points += len(cloud_w)
            n_filled += int(np.count_nonzero(pano[3] != EMPTY_DEPTH))
            if len(batch) >= VM_BATCH:
                writer.write_table(batch.table())  # written before the buffer is reused
        if len(batch):
            writer.write_table(batch.table())
    finally:
        writer.close()
    laps.lap("write")
    return _Range(labels, hi - lo, n_points, n_filled, laps.seconds)


def _write_labels(
    ds: Dataset, rid: str, labels: dict[int, bytes], segmenter: str, kf_tmp: Path
) -> int:
    """The keyframes' table with `semantic_png` and `segmenter` filled, into `kf_tmp`; the
    number of keyframes."""
    kf = pq.read_table(ds.table_path("keyframes", rid))
    missing = [k for k in range(kf.num_rows) if k not in labels]
    if missing:
        raise EgonavDataError(
            f"recording {rid!r}: keyframe {missing[0]} was not segmented (its frame index "
            "lies outside the frames); re-ingest the recording"
        )
    pngs = [labels[k] for k in range(kf.num_rows)]
    kf = _with_column(kf, "semantic_png", pa.array(pngs, pa.binary()))
    kf = _with_column(kf, "segmenter", pa.array([segmenter] * kf.num_rows, pa.string()))
    # columns this toolkit does not know are kept as they are (docs/dataset.md)
    pq.write_table(kf, kf_tmp, **parquet_options(kf.schema))
    return int(kf.num_rows)


def _report(rid: str, parts: list[_Range], keyframes: int, t0: float) -> VmRecordingReport:
    stages: dict[str, float] = {}
    for r in parts:
        for k, v in r.stages.items():
            stages[k] = stages.get(k, 0.0) + v
    n = sum(r.panoramas for r in parts)
    return VmRecordingReport(
        rid,
        "done",
        panoramas=n,
        keyframes=keyframes,
        mean_points=sum(r.points for r in parts) / max(n, 1),
        filled=sum(r.filled for r in parts) / max(n * PIXELS, 1),
        seconds=time.perf_counter() - t0,
        stages=stages,
    )


def build_recording(
    ds: Dataset, rid: str, cfg: VmConfig, segmenter: Segmenter, progress: bool = False
) -> VmRecordingReport:
    """Segment one recording's keyframes and write its panoramas."""
    t0 = time.perf_counter()
    vm_target = ds.table_path("vm", rid)
    kf_path = ds.table_path("keyframes", rid)
    with atomic_path(vm_target) as vm_tmp, atomic_path(kf_path) as kf_tmp:
        r = _render_range(ds, rid, cfg, segmenter, None, vm_tmp, progress)
        a = time.perf_counter()
        n_kf = _write_labels(ds, rid, r.labels, segmenter.name, kf_tmp)
        r.stages["write"] = r.stages.get("write", 0.0) + time.perf_counter() - a
    return _report(rid, [r], n_kf, t0)


_SEGMENTER: tuple[dict[str, Any], Segmenter] | None = None  # this process's, made once


def _segmenter_for(cfg: VmConfig, probe_size: tuple[int, int] | None = None) -> Segmenter:
    global _SEGMENTER
    settings = {k: getattr(cfg, k) for k in ("segmenter", "model", "label_map", "device")}
    settings["pid"] = os.getpid()  # a worker makes its own
    if _SEGMENTER is None or _SEGMENTER[0] != settings:
        seg = make_segmenter(
            cfg.segmenter, cfg.model or None, cfg.label_map or None, cfg.device, probe_size
        )
        _SEGMENTER = (settings, seg)
    return _SEGMENTER[1]


def _keyframe_size(ds: Dataset, ids: list[str]) -> tuple[int, int] | None:
    """(H, W) of the first keyframe of the first of these recordings that has one."""
    for rid in ids:
        path = ds.table_path("keyframes", rid)
        if path.exists():
            t = pq.read_table(path, columns=["width", "height"])
            if t.num_rows:
                return int(t.column("height")[0].as_py()), int(t.column("width")[0].as_py())
    return None


def _keyframe_rows(ds: Dataset, rid: str) -> int:
    """Rows of a recording's keyframes table (0 where it has none: a pose-only recording)."""
    path = ds.table_path("keyframes", rid)
    try:
        return int(pq.ParquetFile(path).metadata.num_rows)
    except FileNotFoundError:
        return 0
    except (OSError, pa.ArrowException):
        return -1  # unreadable: building it reports why


def _vm_rows(ds: Dataset, rid: str) -> int | None:
    """Rows of a recording's vm table, or None where there is none (or it is unreadable)."""
    try:
        return int(pq.ParquetFile(ds.table_path("vm", rid)).metadata.num_rows)
    except (OSError, pa.ArrowException):
        return None


def _build_one(
    root: str,
    cfg_dict: dict[str, Any],
    key: dict[str, Any],
    rid: str,
    force: bool,
    progress: bool = False,
) -> VmRecordingReport:
    """One recording, start to finish (also in a worker process); never raises for it. A
    process ingesting or building the same recording is waited for (its lock)."""
    cfg = VmConfig(**cfg_dict)
    ds = Dataset.open(root)
    with ds.recording_lock(rid):
        return _build_locked(ds, cfg, key, rid, force, progress)


def _nothing_to_do(
    ds: Dataset, key: dict[str, Any], rid: str, force: bool
) -> VmRecordingReport | None:
    """The report of a recording with nothing to build or built before with these settings
    (None: build it); held under its lock."""
    if _keyframe_rows(ds, rid) == 0:
        return VmRecordingReport(
            rid, NOTHING_TO_BUILD, "no keyframes (a pose-only recording): nothing to build"
        )
    done = (ds.marker(rid) or {}).get("vm", {})
    frames_path = ds.table_path("frames", rid)
    frames_sha = file_sha256(frames_path) if frames_path.exists() else None
    if (
        not force
        and done.get("config") == key
        and done.get("frames_sha256") == frames_sha
        and _vm_rows(ds, rid) == done.get("panoramas")
    ):
        return VmRecordingReport(rid, "skipped")
    return None


def _tidy(ds: Dataset, rid: str) -> None:
    """The recording's vm folder (and vm/) removed where a failed build left them empty."""
    vm_dir = ds.table_path("vm", rid).parent
    for d in (vm_dir, vm_dir.parent):
        if d.is_dir() and not any(d.iterdir()):
            d.rmdir()


def _failed(ds: Dataset, rid: str, exc: BaseException) -> VmRecordingReport:
    """A build that raised: reported (the other recordings go on), the dataset as it was."""
    _tidy(ds, rid)
    reason = str(exc) if isinstance(exc, EgonavDataError) else f"{type(exc).__name__}: {exc}"
    return VmRecordingReport(rid, "failed", reason)


def _build_locked(
    ds: Dataset, cfg: VmConfig, key: dict[str, Any], rid: str, force: bool, progress: bool
) -> VmRecordingReport:
    told = _nothing_to_do(ds, key, rid, force)
    if told is not None:
        return told
    ds.remove_temporaries(rid)
    try:
        r = build_recording(ds, rid, cfg, _segmenter_for(cfg), progress)
    except Exception as exc:
        return _failed(ds, rid, exc)
    _mark_built(ds, rid, key, r)
    return r


def _mark_built(ds: Dataset, rid: str, key: dict[str, Any], r: VmRecordingReport) -> None:
    """The recording's json records its visual memory, last."""
    marker = ds.marker(rid) or {}
    frames_path = ds.table_path("frames", rid)
    frames_sha = file_sha256(frames_path) if frames_path.exists() else None
    marker["vm"] = {
        "config": key,
        "frames_sha256": frames_sha,  # what it was built from: a re-ingest shows
        "panoramas": r.panoramas,
        "keyframes_segmented": r.keyframes,
        "mean_points_per_panorama": round(r.mean_points, 1),
        "filled_fraction": round(r.filled, 4),
        "seconds": round(r.seconds, 3),
        "seconds_by_stage": {k: round(v, 3) for k, v in r.stages.items()},
    }
    write_json_atomic(ds.marker_path(rid), marker)


MIN_RANGE_S = 20.0
"""A recording is split into ranges of frames, each for a worker, only where they hold at
least this many seconds (each range lifts the keyframes of `window_s` before it again)."""


def _ranges(n_frames: int, pieces: int) -> list[tuple[int, int]]:
    """`pieces` ranges of frames that together cover 0..n_frames-1, their bounds multiples of
    VM_BATCH (the row groups come out as the whole build's)."""
    size = max(VM_BATCH, math.ceil(n_frames / max(pieces, 1) / VM_BATCH) * VM_BATCH)
    return [(a, min(a + size, n_frames)) for a in range(0, n_frames, size)]


def _build_range(
    root: str, cfg_dict: dict[str, Any], rid: str, lo: int, hi: int, part: str
) -> _Range | VmRecordingReport:
    """Frames lo..hi-1 of a recording into the file `part` (in a worker process); a failed
    report where it raises. The caller holds the recording's lock and merges the parts."""
    cfg = VmConfig(**cfg_dict)
    ds = Dataset.open(root)
    try:
        return _render_range(ds, rid, cfg, _segmenter_for(cfg), (lo, hi), Path(part))
    except Exception as exc:
        Path(part).unlink(missing_ok=True)
        reason = str(exc) if isinstance(exc, EgonavDataError) else f"{type(exc).__name__}: {exc}"
        return VmRecordingReport(rid, "failed", reason)


def _task(kind: str, args: tuple[Any, ...]) -> Any:
    """One call of the worker pool: a whole recording, or a range of one."""
    return _build_one(*args) if kind == "whole" else _build_range(*args)


def _merge_ranges(
    ds: Dataset,
    rid: str,
    key: dict[str, Any],
    segmenter: str,
    parts: list[Path],
    results: list[Any],
    t0: float,
) -> VmRecordingReport:
    """A recording built in ranges: their files, in order, into its vm table (a row group
    at a time), its keyframes' labels, its json. Removes the parts."""
    try:
        failed = [r for r in results if isinstance(r, VmRecordingReport)]
        if failed:
            return failed[0]
        ranges: list[_Range] = results
        a = time.perf_counter()
        labels = {k: png for r in ranges for k, png in r.labels.items()}
        with (
            atomic_path(ds.table_path("vm", rid)) as vm_tmp,
            atomic_path(ds.table_path("keyframes", rid)) as kf_tmp,
        ):
            writer = _vm_writer(vm_tmp)
            try:
                for part in parts:
                    pf = pq.ParquetFile(part)
                    for g in range(pf.metadata.num_row_groups):
                        writer.write_table(pf.read_row_group(g))
            finally:
                writer.close()
            n_kf = _write_labels(ds, rid, labels, segmenter, kf_tmp)
        r = _report(rid, ranges, n_kf, t0)
        r.stages["merge"] = time.perf_counter() - a
        _mark_built(ds, rid, key, r)
        return r
    except Exception as exc:
        return _failed(ds, rid, exc)
    finally:
        for part in parts:
            part.unlink(missing_ok=True)
        _tidy(ds, rid)


def _frame_rows(ds: Dataset, rid: str) -> int:
    try:
        return int(pq.ParquetFile(ds.table_path("frames", rid)).metadata.num_rows)
    except (OSError, pa.ArrowException):
        return 0


def build_vm(
    dataset: str | Path,
    config: VmConfig | None = None,
    *,
    force: bool = False,
    progress: bool = False,
    workers: int = 1,
    recording_ids: list[str] | None = None,
) -> VmReport:
    """Segment and render the visual memory of every recording of a dataset.

    A recording is skipped when its json already records a visual memory made with the same
    settings (`force` redoes it). A bad recording is reported and the rest go on; the
    dataset as a whole (not a dataset, another format, nothing but pose-only recordings)
    raises DatasetError; a pose-only recording among others has nothing to build
    (`NOTHING_TO_BUILD`). `workers` recordings are built at once in separate processes;
    where there are fewer recordings than workers, a recording is split into ranges of its
    frames (at least MIN_RANGE_S each) that the idle workers render side by side, merged
    into the table a single build writes. An interrupt stops them (their temporaries
    removed) and propagates; a re-run finishes.
    """
    cfg = config or VmConfig()
    if workers < 1:
        raise ConfigError(f"workers must be at least 1, got {workers}")
    ds = Dataset.open(dataset)
    if isinstance(recording_ids, str):  # one id, not its letters
        recording_ids = [recording_ids]
    ids = recording_ids or ds.recording_ids()
    if not ids:
        raise DatasetError(
            f"dataset {str(dataset)!r} holds no ingested recording; run egonav-ingest first"
        )
    if all(_keyframe_rows(ds, rid) == 0 for rid in ids):
        raise DatasetError(
            f"dataset {str(dataset)!r} holds no keyframes: its {len(ids)} recording(s) are "
            "pose only (ingested without colour and depth), and a visual memory is made "
            "from keyframes; ingest recordings with colour and depth"
        )
    # a model that is not one, or does not fit, is refused before any recording is touched;
    # it is probed at the size of the first keyframes
    _segmenter_for(cfg, _keyframe_size(ds, ids) if cfg.segmenter in MODEL_SEGMENTERS else None)
    key = cfg.key()
    report = VmReport(str(dataset))
    args: list[tuple[str, dict[str, Any], dict[str, Any], str, bool]] = [
        (str(ds.root), asdict(cfg), key, rid, force) for rid in ids
    ]
    spare = workers // len(ids)
    min_frames = max(1, round(MIN_RANGE_S * float(ds.info.get("fps", 20.0))))
    pieces = {rid: min(spare, _frame_rows(ds, rid) // min_frames) for rid in ids}
    if workers > 1 and any(n >= 2 for n in pieces.values()):
        report.recordings.extend(
            _build_in_ranges(ds, cfg, key, ids, pieces, force, workers, progress)
        )
    elif workers == 1 or len(ids) == 1:
        for root, cfg_dict, key_, rid, redo in tqdm(
            args, disable=not progress, desc="recordings", unit="rec"
        ):
            report.recordings.append(_build_one(root, cfg_dict, key_, rid, redo, progress))
    else:
        report.recordings.extend(
            _in_pool([("whole", a) for a in args], ids, cfg, workers, progress)
        )
    if any(r.status == "done" for r in report.recordings):
        _record_settings(ds, key)
    return report


def _in_pool(
    tasks: list[tuple[str, tuple[Any, ...]]],
    ids: list[str],
    cfg: VmConfig,
    workers: int,
    progress: bool,
) -> list[Any]:
    """`_task` over the tasks in worker processes; `ids`: each task's recording."""
    return map_in_processes(
        _task,
        tasks,
        workers,
        "egonav_data.pipeline.build_vm",
        lambda k, exc: VmRecordingReport(ids[k], "failed", f"worker failed: {exc}"),
        progress,
        fork_ok=cfg.segmenter not in MODEL_SEGMENTERS,  # a loaded model's threads
    )


def _build_in_ranges(
    ds: Dataset,
    cfg: VmConfig,
    key: dict[str, Any],
    ids: list[str],
    pieces: dict[str, int],
    force: bool,
    workers: int,
    progress: bool,
) -> list[VmRecordingReport]:
    """Recordings of `pieces` >= 2 as ranges of frames (under their locks, held here), the
    others whole, all in one pool; then each ranged recording merged."""
    t0 = time.perf_counter()
    root, cfg_dict = str(ds.root), asdict(cfg)
    out: dict[str, VmRecordingReport] = {}
    tasks: list[tuple[str, tuple[Any, ...]]] = []
    task_ids: list[str] = []
    parts: dict[str, list[Path]] = {}
    with contextlib.ExitStack() as locks:
        for rid in ids:
            if pieces[rid] < 2:
                tasks.append(("whole", (root, cfg_dict, key, rid, force)))
                task_ids.append(rid)
                continue
            locks.enter_context(ds.recording_lock(rid))
            told = _nothing_to_do(ds, key, rid, force)
            if told is not None:
                out[rid] = told
                continue
            ds.remove_temporaries(rid)
            target = ds.table_path("vm", rid)
            target.parent.mkdir(parents=True, exist_ok=True)
            parts[rid] = []
            for c, (lo, hi) in enumerate(_ranges(_frame_rows(ds, rid), pieces[rid])):
                part = temporary_path(target.with_name(f"range-{c:03d}.parquet"))
                parts[rid].append(part)
                tasks.append(("range", (root, cfg_dict, rid, lo, hi, str(part))))
                task_ids.append(rid)
        try:
            results = _in_pool(tasks, task_ids, cfg, workers, progress)
        except BaseException:
            for rid, ps in parts.items():
                for p in ps:
                    p.unlink(missing_ok=True)
                _tidy(ds, rid)
            raise
        seg_name = _segmenter_for(cfg).name
        for rid in ids:
            if rid in parts:
                mine = [r for r, t in zip(results, task_ids, strict=True) if t == rid]
                out[rid] = _merge_ranges(ds, rid, key, seg_name, parts[rid], mine, t0)
            elif rid not in out:
                out[rid] = results[task_ids.index(rid)]
    return [out[rid] for rid in ids]


def _record_settings(ds: Dataset, key: dict[str, Any]) -> None:
    """The settings of the latest build in `meta/info.json` (each recording's marker holds
    those it was built with: where several builds filled one dataset, the markers decide)."""
    with ds.edit_info() as info:
        info.setdefault("vm", {})["built_with"] = key
