"""Exact, fast reads of a dataset: what the model side imports.

Everything is addressed by `(recording_id, frame_index)`. A frame without a panorama is a
`KeyError` that names it, never a neighbour's panorama. Reads open a recording's partition file
once and touch only the row groups that hold the rows asked for (found from the row groups'
`frame_index` statistics). Panoramas come back as views of the Arrow buffers that Parquet
decoded into, without a copy.

Before a recording's panoramas are handed out, its `vm/` rows are checked against its frames:
the same count, `frame_index` and `t_ns`, and the frames file the visual memory was built from
(its SHA-256 in the recording's marker). A mismatch is a `DatasetError` that says to rebuild.
"""

from __future__ import annotations

import hashlib
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from ..config import SPLITS
from ..errors import DatasetError
from ..stages.depth import decode_depth_png
from ..types import CameraIntrinsics
from .layout import (
    IMAGE_COLUMNS,
    KEYFRAMES_SCHEMA,
    PANORAMA_BYTES,
    PANORAMA_SHAPE,
    Dataset,
    column_array,
    decode_color_jpeg,
    read_part,
)

ANY_SPLIT = "any"


def file_sha256(path: Path) -> str:
    """SHA-256 of a file's bytes (a frames file is small: a 60 s recording is ~100 kB)."""
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class KeyframeImages:
    """One keyframe, decoded: rgb (H, W, 3) uint8; depth_m (H, W) float32, 0 = invalid;
    labels (H, W) uint8 class ids or None before segmentation; groundtruth (H, W) uint8 or
    None; camera intrinsics; t_world_camera (4, 4)."""

    recording_id: str
    index: int
    frame_index: int
    t_ns: int
    rgb: NDArray[np.uint8]
    depth_m: NDArray[np.float32]
    labels: NDArray[np.uint8] | None
    groundtruth: NDArray[np.uint8] | None
    camera: CameraIntrinsics
    t_world_camera: NDArray[np.float64]


def decode_png(data: bytes | None) -> NDArray[Any] | None:
    """An 8- or 16-bit PNG as it was written (None stays None)."""
    if not data:
        return None
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DatasetError("a keyframe's PNG column holds bytes that are not a readable PNG")
    return np.asarray(img)


def keyframe_from_row(table: pa.Table, i: int, recording_id: str = "") -> KeyframeImages:
    """Row `i` of a keyframes table, decoded."""

    def get(name: str) -> Any:
        return table.column(name)[i].as_py() if name in table.schema.names else None

    png = get("depth_png_mm")
    try:
        depth = decode_depth_png(png) if png else None
    except ValueError:
        depth = None
    if depth is None:
        raise DatasetError(
            f"recording {recording_id!r}: keyframe row {i} has no readable depth_png_mm "
            "(16-bit PNG, mm); re-ingest the recording"
        )
    jpeg = get("color_jpeg")
    rgb = decode_color_jpeg(jpeg) if jpeg else np.zeros((*depth.shape, 3), np.uint8)
    cam = CameraIntrinsics(get("fx"), get("fy"), get("cx"), get("cy"), get("width"), get("height"))
    t_wc = np.asarray(get("T_world_camera"), np.float64).reshape(4, 4)
    return KeyframeImages(
        recording_id,
        int(get("keyframe_index")),
        int(get("frame_index")),
        int(get("t_ns")),
        rgb,
        depth,
        decode_png(get("semantic_png")),
        decode_png(get("semantic_groundtruth_png")),
        cam,
        t_wc,
    )


def panorama_views(column: pa.ChunkedArray | pa.Array, where: str) -> NDArray[np.uint8]:
    """(K, 5, 180, 360) uint8 over a binary column's buffers (no copy for one chunk)."""
    chunks = column.chunks if isinstance(column, pa.ChunkedArray) else [column]
    out = []
    for chunk in chunks:
        if len(chunk) == 0:
            continue
        if chunk.null_count:
            raise DatasetError(f"{where}: a panorama is null; rebuild with egonav-build-vm --force")
        _, off_buf, data_buf = chunk.buffers()
        offsets = np.frombuffer(off_buf, np.int32, len(chunk) + 1, chunk.offset * 4)
        if np.any(np.diff(offsets) != PANORAMA_BYTES):
            k = int(np.argmax(np.diff(offsets) != PANORAMA_BYTES))
            raise DatasetError(
                f"{where}: panorama {k} has {int(offsets[k + 1] - offsets[k])} bytes, not "
                f"{PANORAMA_BYTES} ({'x'.join(map(str, PANORAMA_SHAPE))} uint8); rebuild with "
                "egonav-build-vm --force"
            )
        data = np.frombuffer(data_buf, np.uint8, PANORAMA_BYTES * len(chunk), int(offsets[0]))
        view = data.reshape(len(chunk), *PANORAMA_SHAPE)
        view.flags.writeable = False  # Arrow's memory: a caller's write would corrupt it
        out.append(view)
    if not out:
        return np.zeros((0, *PANORAMA_SHAPE), np.uint8)
    return out[0] if len(out) == 1 else np.concatenate(out)


class _VmFile:
    """One recording's vm partition: its index (frame_index, t_ns by row) read once, and the
    row groups that hold each frame. Each thread reads through a Parquet file of its own:
    one pyarrow ParquetFile read from several threads at once (the VAE's prefetching
    batches) failed with "ReadRangeCache did not find matching cache entry", or crashed."""

    def __init__(self, path: Path, recording_id: str) -> None:
        self.where = f"recording {recording_id!r} ({path})"
        self._path = path
        self._local = threading.local()
        self._local.file = pq.ParquetFile(path)
        index = self.file.read(columns=["frame_index", "t_ns"])
        self.frame_index = column_array(index, "frame_index").astype(np.int64)
        self.t_ns = column_array(index, "t_ns").astype(np.int64)
        md = self.file.metadata
        sizes = [md.row_group(g).num_rows for g in range(md.num_row_groups)]
        self.group_start = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self._order = np.argsort(self.frame_index, kind="stable")  # rows by frame, once

    @property
    def file(self) -> pq.ParquetFile:
        """This thread's Parquet file of the partition (opened on its first read)."""
        f = getattr(self._local, "file", None)
        if f is None:
            f = self._local.file = pq.ParquetFile(self._path)
        return f

    def rows(self, frame_indices: NDArray[np.int64]) -> NDArray[np.int64]:
        """The row of each frame; KeyError naming the first frame without a panorama."""
        if not len(self._order):
            if len(frame_indices):
                raise KeyError(f"{self.where}: frame {int(frame_indices[0])} has no panorama")
            return np.zeros(0, np.int64)
        at = np.searchsorted(self.frame_index, frame_indices, sorter=self._order)
        rows = self._order[np.minimum(at, len(self._order) - 1)]
        bad = self.frame_index[rows] != frame_indices
        if bad.any():
            raise KeyError(
                f"{self.where}: frame {int(frame_indices[np.argmax(bad)])} has no panorama"
            )
        return np.asarray(rows, np.int64)

    def read_rows(self, rows: NDArray[np.int64]) -> NDArray[np.uint8]:
        """Panoramas of these rows (any order), reading only their row groups."""
        groups = np.unique(np.searchsorted(self.group_start, rows, side="right") - 1)
        table = self.file.read_row_groups(groups.tolist(), columns=["panorama"])
        views = panorama_views(table.column("panorama"), self.where)
        # rows within the groups read: each group's rows are contiguous
        starts = self.group_start[groups]
        sizes = self.group_start[groups + 1] - starts
        base = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        g = np.searchsorted(starts, rows, side="right") - 1
        local = base[g] + rows - starts[g]
        if len(local) == len(views) and np.array_equal(local, np.arange(len(views))):
            return views
        return views[local]


class DatasetReader:
    """Reads of one dataset folder (or a `Dataset`). Only recordings whose marker says done
    are listed; any recording id can be asked for by name.

    >>> r = DatasetReader("data/egonav")
    >>> r.recordings(split="train")
    >>> r.frames("walk_01")["position_m"]        # (N, 3)
    >>> r.panorama("walk_01", 120)               # (5, 180, 360) uint8
    """

    def __init__(self, dataset: str | Path | Dataset) -> None:
        self.dataset = dataset if isinstance(dataset, Dataset) else Dataset.open(dataset)
        self._vm: dict[str, _VmFile] = {}
        self._frames: dict[str, dict[str, NDArray[Any]]] = {}

    # ------------------------------------------------------------ recordings
    def recordings(self, split: str | None = ANY_SPLIT) -> list[str]:
        """Done recordings, sorted; those of one split (`train`, `val`, `test`, or None for
        recordings without one) when `split` names it."""
        if split not in (*SPLITS, None, ANY_SPLIT):
            raise DatasetError(
                f"unknown split {split!r}; splits are {', '.join(SPLITS)} (or None for "
                "recordings without one)"
            )
        markers = self.dataset.markers()
        ids = [k for k, m in markers.items() if m.get("status") == "done"]
        if split != ANY_SPLIT:
            ids = [k for k in ids if markers[k].get("split") == split]
        return sorted(ids)

    def marker(self, recording_id: str) -> dict[str, Any]:
        return self.dataset.done_marker(recording_id)

    def split(self, recording_id: str) -> str | None:
        split = self.marker(recording_id).get("split")
        return str(split) if split is not None else None

    # ------------------------------------------------------------ tables
    def _done_table(self, table: str, recording_id: str) -> Path:
        """The file of a done recording's table; KeyError for a recording not done, and a
        DatasetError where its marker says done but the file is gone (damage)."""
        self.marker(recording_id)
        path = self.dataset.table_path(table, recording_id)
        if not path.exists():
            raise DatasetError(
                f"recording {recording_id!r}: its marker says done but {path} is missing; "
                "re-ingest it with egonav-ingest --force"
            )
        return path

    def frames(self, recording_id: str) -> dict[str, NDArray[Any]]:
        """The frames of one recording as numpy: `t_ns` (N,), `position_m` (N, 3),
        `orientation_xyzw` (N, 4), `segment_id` (N,), `track_id` (N,), ... Read once and
        shared by later calls, so every array is read-only: copy one to change it
        (`f["position_m"].copy()`)."""
        if recording_id not in self._frames:
            table = read_part(self._done_table("frames", recording_id))
            columns = {n: column_array(table, n) for n in table.column_names}
            for a in columns.values():  # zero-copy ones are already; the rest (bool) too
                a.flags.writeable = False
            self._frames[recording_id] = columns
        return self._frames[recording_id]

    def keyframes(self, recording_id: str, images: bool = False) -> dict[str, NDArray[Any]]:
        """The keyframes of one recording as numpy (read-only arrays where they share the
        table's memory: copy one to change it); `T_world_camera` (K, 4, 4). With
        `images`, the columns `color_jpeg`, `depth_png_mm`, `semantic_png` hold the encoded
        bytes (JPEG, 16-bit PNG in mm, 8-bit PNG); `keyframe()` decodes one, and
        `load_keyframes(..., decode=True)` all of them."""
        self.marker(recording_id)
        path = self.dataset.table_path("keyframes", recording_id)
        if not path.exists():
            cols = [f.name for f in KEYFRAMES_SCHEMA if images or f.name not in IMAGE_COLUMNS]
            return {
                c: np.zeros((0, 4, 4) if c == "T_world_camera" else 0)
                for c in cols
                if c != "recording_id"
            }
        names = pq.ParquetFile(path).schema_arrow.names
        cols = [c for c in names if images or c not in IMAGE_COLUMNS]
        table = read_part(path, cols)
        out = {n: column_array(table, n) for n in table.column_names}
        out["T_world_camera"] = out["T_world_camera"].reshape(-1, 4, 4)
        return out

    def keyframe(self, recording_id: str, keyframe_index: int) -> KeyframeImages:
        """One keyframe, decoded (colour, depth in m, labels)."""
        self.marker(recording_id)
        path = self.dataset.table_path("keyframes", recording_id)
        pf = pq.ParquetFile(path)
        index = column_array(pf.read(columns=["keyframe_index"]), "keyframe_index")
        hit = np.flatnonzero(index == keyframe_index)
        if not len(hit):
            raise KeyError(
                f"recording {recording_id!r} has no keyframe {keyframe_index} "
                f"({len(index)} keyframes)"
            )
        table = pf.read()
        return keyframe_from_row(table, int(hit[0]), recording_id)

    # ------------------------------------------------------------ panoramas
    def has_panoramas(self, recording_id: str) -> bool:
        return self.dataset.table_path("vm", recording_id).exists()

    def is_pose_only(self, recording_id: str) -> bool:
        """Whether the recording has no keyframes (ingested pose only, or with no image a
        keyframe could take), so no visual memory can be built for it. Its keyframes table
        missing is damage, not pose only: a DatasetError that says to ingest it again."""
        if self.has_panoramas(recording_id):
            return False
        path = self._done_table("keyframes", recording_id)
        return int(pq.ParquetFile(path).metadata.num_rows) == 0

    def _vm_file(self, recording_id: str) -> _VmFile:
        if recording_id in self._vm:
            return self._vm[recording_id]
        marker = self.marker(recording_id)
        path = self.dataset.table_path("vm", recording_id)
        if not path.exists() and self.is_pose_only(recording_id):
            raise DatasetError(
                f"recording {recording_id!r} is pose only (ingested without colour and depth, "
                "so no keyframes): it has no visual memory, and none can be built for it; "
                "read its frames, or ingest the recording with its images"
            )
        if not path.exists() or "vm" not in marker:
            raise DatasetError(
                f"recording {recording_id!r} has no visual memory (no {path.parent.name} in "
                f"vm/); run egonav-build-vm {self.dataset.root}"
            )
        vm = _VmFile(path, recording_id)
        self._check_vm(recording_id, vm, marker)
        self._vm[recording_id] = vm
        return vm

    def _check_vm(self, rid: str, vm: _VmFile, marker: dict[str, Any]) -> None:
        fix = f"rebuild it: egonav-build-vm {self.dataset.root} --force"
        frames_path = self.dataset.table_path("frames", rid)
        built_from = marker["vm"].get("frames_sha256")
        if built_from is not None and built_from != file_sha256(frames_path):
            raise DatasetError(
                f"recording {rid!r}: its visual memory was built from other frames (the "
                f"recording was ingested again since); {fix}"
            )
        f = self.frames(rid)
        fi, ft = f["frame_index"].astype(np.int64), f["t_ns"].astype(np.int64)
        if len(vm.frame_index) != len(fi):
            raise DatasetError(
                f"recording {rid!r}: vm/ holds {len(vm.frame_index)} panoramas for "
                f"{len(fi)} frames; {fix}"
            )
        for name, a, b in (("frame_index", vm.frame_index, fi), ("t_ns", vm.t_ns, ft)):
            if not np.array_equal(a, b):
                k = int(np.argmax(a != b))
                raise DatasetError(
                    f"recording {rid!r}: vm/ row {k} has {name} {int(a[k])}, the frame there "
                    f"has {int(b[k])}; {fix}"
                )

    def panorama(self, recording_id: str, frame_index: int) -> NDArray[np.uint8]:
        """(5, 180, 360) uint8 panorama of one frame (R, G, B, D, S); KeyError if it has none."""
        return self.panoramas(recording_id, [frame_index])[0]

    def panoramas(
        self, recording_id: str, frame_indices: Sequence[int] | NDArray[np.int64] | None = None
    ) -> NDArray[np.uint8]:
        """(K, 5, 180, 360) uint8 panoramas of these frames (all when None), in the order
        asked; KeyError naming the first frame without one. Read-only views where possible."""
        vm = self._vm_file(recording_id)
        if frame_indices is None:
            rows = np.arange(len(vm.frame_index), dtype=np.int64)
        else:
            rows = vm.rows(_frame_indices(frame_indices, vm.where))
        if not len(rows):
            return np.zeros((0, *PANORAMA_SHAPE), np.uint8)
        return vm.read_rows(rows)

    def iter_panoramas(
        self, recording_ids: Sequence[str] | None = None
    ) -> Iterator[tuple[str, NDArray[np.int64], NDArray[np.uint8]]]:
        """Every panorama in storage order, a row group at a time: (recording_id,
        frame_index (B,), panoramas (B, 5, 180, 360) uint8 read-only views). For sequential
        passes (VAE training, latent caching). Of every recording where `recording_ids` is
        None, pose-only ones (no keyframes, so no panoramas) left out; one id or several."""
        if isinstance(recording_ids, str):
            recording_ids = [recording_ids]
        if recording_ids is None:
            recording_ids = [r for r in self.recordings() if not self.is_pose_only(r)]
        for rid in recording_ids:
            vm = self._vm_file(rid)
            for g in range(vm.file.metadata.num_row_groups):
                table = vm.file.read_row_group(g, columns=["panorama"])
                a, b = vm.group_start[g], vm.group_start[g + 1]
                yield rid, vm.frame_index[a:b], panorama_views(table.column("panorama"), vm.where)


_INDEX_MAX = 2**62
"""Beyond any frame index (int32 in the tables); larger ones are refused before the cast."""


def _frame_indices(given: Any, where: str) -> NDArray[np.int64]:
    """Frame indices as int64 (K,); TypeError for what is no whole number (3.7 is no frame,
    and truncating it would hand back frame 3's panorama; "5" is no number)."""
    a = np.asarray(given)
    if a.size == 0:
        return np.zeros(0, np.int64)
    if a.dtype.kind in "iuf":
        flat = a.reshape(-1)
        whole = np.isfinite(flat) & (flat == np.round(flat)) if a.dtype.kind == "f" else None
        if whole is not None and not whole.all():
            raise TypeError(
                f"{where}: frame index {flat[np.argmax(~whole)].item()!r} is not a whole number; "
                "frame indices are integers (the frames' frame_index)"
            )
        big = (flat > _INDEX_MAX) | (flat < -_INDEX_MAX)
        if big.any():  # no frame; cast to int64 it would name another one
            raise KeyError(f"{where}: frame {flat[np.argmax(big)].item()!r} has no panorama")
        return flat.astype(np.int64)
    raise TypeError(
        f"{where}: frame indices must be integers, got {str(given)[:80]!r} ({a.dtype}); pass "
        "the frames' frame_index values"
    )


def load_panoramas(
    dataset: str | Path | Dataset,
    recording_id: str,
    frame_indices: Sequence[int] | NDArray[np.int64] | None = None,
) -> NDArray[np.uint8]:
    """(K, 5, 180, 360) uint8 panoramas of a recording (all frames, or those asked for);
    KeyError for a frame without one."""
    return DatasetReader(dataset).panoramas(recording_id, frame_indices)
