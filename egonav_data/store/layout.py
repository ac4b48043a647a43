"""The dataset on disk (format version 1, docs/dataset.md): layout, atomic writes, loaders.

Every file is written under a hidden temporary name in its final folder and renamed into
place, so a reader (ours, pyarrow, DuckDB, ...) never sees half a file: Parquet readers skip
names that start with a dot. A recording counts as present only once its marker
`meta/recordings/<id>.json` says `done`; the marker is written last.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from .._version import __version__
from ..atomic import (
    TMP_PREFIX,
    remove_stale_temporaries,
    temporary_path,
    write_json_atomic,
)
from ..classes import CLASS_NAMES
from ..errors import DatasetError

FORMAT_VERSION = 1
INFO_PATH = "meta/info.json"
RECORDINGS_DIR = "meta/recordings"
LOCKS_DIR = "meta/locks"
INFO_LOCK = "=info"
"""The lock of meta/info.json: a name no recording id takes (ids never hold '=')."""
TABLES = ("frames", "keyframes", "vm")
PART_NAME = "part-0.parquet"

VEC3 = pa.list_(pa.float64(), 3)
FRAMES_SCHEMA = pa.schema(
    [
        ("frame_index", pa.int32()),
        ("t_ns", pa.int64()),
        ("segment_id", pa.int32()),
        ("position_m", VEC3),
        ("orientation_xyzw", pa.list_(pa.float64(), 4)),
        ("velocity_mps", VEC3),
        ("angular_velocity_radps", VEC3),
        ("is_keyframe", pa.bool_()),
        ("keyframe_index", pa.int32()),
        ("track_id", pa.int32()),
    ]
)
KEYFRAMES_SCHEMA = pa.schema(
    [
        ("keyframe_index", pa.int32()),
        ("frame_index", pa.int32()),
        ("t_ns", pa.int64()),
        ("image_t_ns", pa.int64()),
        ("T_world_camera", pa.list_(pa.float64(), 16)),
        ("fx", pa.float64()),
        ("fy", pa.float64()),
        ("cx", pa.float64()),
        ("cy", pa.float64()),
        ("width", pa.int32()),
        ("height", pa.int32()),
        ("color_jpeg", pa.binary()),
        ("depth_png_mm", pa.binary()),
        ("semantic_png", pa.binary()),
        ("segmenter", pa.string()),
        ("semantic_groundtruth_png", pa.binary()),
    ]
)


VM_SCHEMA = pa.schema(
    [
        ("frame_index", pa.int32()),
        ("t_ns", pa.int64()),
        ("panorama", pa.binary()),
    ]
)
PANORAMA_SHAPE = (5, 180, 360)
PANORAMA_BYTES = 5 * 180 * 360  # 324,000
SCHEMAS = {"frames": FRAMES_SCHEMA, "keyframes": KEYFRAMES_SCHEMA, "vm": VM_SCHEMA}
"""What each table's files hold. `recording_id` is not among the columns: the partition folder
`recording_id=<id>` carries it, so that pyarrow, pandas, DuckDB and Polars read a table folder
as it is (a column both in the files and in the folder names is a conflict to pyarrow and
pandas); every reader of a table folder, ours included, shows it as a string column."""

_TYPED = re.compile(
    r"(?i)[+-]?(\d+\.?\d*|\.\d+)(e[+-]?\d+)?|nan|inf(inity)?|true|false|null|none"
    r"|\d{4}-\d{1,2}-\d{1,2}([t_ ].*)?|\d{1,2}:\d{2}(:\d{2})?.*"
)


def typed_safe_id(recording_id: str) -> str:
    """A recording id that no reader of the partition folders takes for a number, a date or a
    boolean (`0001` would come back from pyarrow, DuckDB and Polars as the integer 1): such
    names get `rec_` in front."""
    return f"rec_{recording_id}" if _TYPED.fullmatch(recording_id) else recording_id


def read_part(path: Path, columns: Sequence[str] | None = None) -> pa.Table:
    """One partition file as it is, without partition columns (files written before the
    partition folder alone carried the id still hold a `recording_id` column: it is dropped)."""
    pf = pq.ParquetFile(path)
    names = pf.schema_arrow.names
    want = [c for c in (columns or names) if c != "recording_id"]
    missing = [c for c in want if c not in names]
    if missing:
        raise DatasetError(
            f"{path} has no column {missing[0]!r} (columns: {', '.join(names)}); it was written "
            "by another tool or version: re-ingest the recording"
        )
    return pf.read(columns=want)


def with_recording_id(table: pa.Table, recording_id: str) -> pa.Table:
    """The table with `recording_id` (string) as its first column, as a table folder shows it."""
    return table.add_column(
        0, "recording_id", pa.array([recording_id] * table.num_rows, pa.string())
    )


def parquet_options(schema: pa.Schema) -> dict[str, Any]:
    """Writer options for a table: zstd; dictionaries and min/max statistics only for the
    small columns (images and panoramas are unique blobs: both would only cost time)."""
    small = [f.name for f in schema if not pa.types.is_binary(f.type)]
    return {"compression": "zstd", "use_dictionary": small, "write_statistics": small}


def _creation_leftover(p: Path) -> bool:
    """What a creator racing us leaves before info.json exists: meta/ with temporaries only."""
    return (
        p.name == "meta" and p.is_dir() and all(q.name.startswith(TMP_PREFIX) for q in p.iterdir())
    )


class Dataset:
    """A dataset folder. `Dataset.create_or_open` checks the format version."""

    def __init__(self, root: Path, info: dict[str, Any]) -> None:
        self.root = root
        self.info = info

    # ------------------------------------------------------------ opening
    @classmethod
    def open(cls, root: str | Path) -> Dataset:
        r = Path(root)
        info_path = r / INFO_PATH
        if not info_path.exists():
            raise DatasetError(
                f"{str(r)!r} is not an EgoNav dataset (no {INFO_PATH}); make one with egonav-ingest"
            )
        try:
            info = json.loads(info_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise DatasetError(f"{info_path} is unreadable: {exc}") from None
        version = info.get("format_version")
        if version != FORMAT_VERSION:
            raise DatasetError(
                f"dataset {str(r)!r} has format_version {version!r}; this toolkit reads and writes "
                f"version {FORMAT_VERSION}. Write to a new folder, or use the toolkit version "
                "that made it"
            )
        return cls(r, info)

    @classmethod
    def create_or_open(cls, root: str | Path, config: dict[str, Any], fps: float) -> Dataset:
        """Open a dataset, or make one in a new or empty folder. Safe against racing creators."""
        r = Path(root)
        if (r / INFO_PATH).exists():
            return cls.open(r)
        if r.exists() and not r.is_dir():
            raise DatasetError(f"output {str(r)!r} is a file; give a folder for the dataset")
        if r.is_dir() and any(not _creation_leftover(p) for p in r.iterdir()):
            raise DatasetError(
                f"output folder {str(r)!r} is not empty and is not an EgoNav dataset (no "
                f"{INFO_PATH}); choose a new or empty folder"
            )
        info = {
            "format_version": FORMAT_VERSION,
            "fps": fps,
            "class_names": list(CLASS_NAMES),
            "units": {
                "position": "m",
                "time": "ns",
                "depth": "m (PNG: mm, 0 invalid)",
                "velocity": "m/s",
                "angular_velocity": "rad/s",
            },
            "frames": {
                "world": "W, +Z up",
                "body": "x forward, y left, z up",
                "camera": "optical: x right, y down, z forward",
            },
            "vm": {
                "rows": 180,
                "cols": 360,
                "channels": ["R", "G", "B", "D", "S"],
                "depth_max_m": 10.0,
                "window_s": 5.0,
                "max_keyframes": 32,
            },
            "config": config,
            "tool": "egonav",
            "tool_version": __version__,
            "created_unix_s": round(time.time(), 3),
        }
        (r / "meta").mkdir(parents=True, exist_ok=True)
        tmp = temporary_path(r / INFO_PATH)
        tmp.write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
        try:
            os.link(tmp, r / INFO_PATH)  # fails if another process made it first
        except FileExistsError:
            pass
        finally:
            tmp.unlink()
        return cls.open(r)

    def update_info(self, changes: dict[str, Any]) -> None:
        """Set top-level entries of `meta/info.json` (see `edit_info`)."""
        with self.edit_info() as info:
            info.update(changes)

    @contextlib.contextmanager
    def edit_info(self) -> Iterator[dict[str, Any]]:
        """`meta/info.json` as a dict to change in place, rewritten whole and atomically when
        the block ends (not where it raises), under the dataset's info lock: two processes
        that edit it at once (shards, an ingest beside a build-vm) both keep their entries."""
        path = self.root / INFO_PATH
        with self._flock(INFO_LOCK):
            info = dict(json.loads(path.read_text()))
            yield info
            write_json_atomic(path, info)
        self.info = info

    # ------------------------------------------------------------ layout
    def table_path(self, table: str, recording_id: str) -> Path:
        return self.root / table / f"recording_id={recording_id}" / PART_NAME

    def marker_path(self, recording_id: str) -> Path:
        return self.root / RECORDINGS_DIR / f"{recording_id}.json"

    @contextlib.contextmanager
    def recording_lock(self, recording_id: str) -> Iterator[None]:
        """Hold the recording for writing: another process that ingests or builds the same
        recording of this dataset waits here until this one is done. Without it, two runs
        over one recording remove each other's temporaries. Recordings of other ids go on
        side by side (`--shard`).

        An advisory `flock` on `meta/locks/<recording>.lock`: the system releases it when a
        process dies, so it is never stale, and the file is removed (while still held) when
        the holder is done, so nothing is left behind; a waiter that then finds its file
        gone or replaced opens it again."""
        with self._flock(recording_id):
            yield

    @contextlib.contextmanager
    def _flock(self, name: str) -> Iterator[None]:
        """An exclusive advisory lock on `meta/locks/<name>.lock` (`recording_lock`)."""
        try:
            import fcntl
        except ImportError:  # no flock on this system: run as before
            yield
            return
        folder = self.root / LOCKS_DIR
        path = folder / f"{name}.lock"
        while True:
            try:  # another holder may remove the folder at any moment: then try again
                folder.mkdir(parents=True, exist_ok=True)
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            except (FileNotFoundError, FileExistsError):
                continue
            fcntl.flock(fd, fcntl.LOCK_EX)
            try:
                held = os.fstat(fd).st_ino == os.stat(path).st_ino
            except FileNotFoundError:
                held = False
            if held:
                break
            os.close(fd)
        try:
            yield
        finally:
            path.unlink(missing_ok=True)
            with contextlib.suppress(OSError):
                folder.rmdir()  # only when no other lock is in it
            os.close(fd)

    def remove_temporaries(self, recording_id: str) -> int:
        """Temporaries a killed run left for this recording (its partitions, its marker)."""
        n = remove_stale_temporaries(self.marker_path(recording_id).parent, f"{recording_id}.json.")
        for table in TABLES:
            n += remove_stale_temporaries(self.table_path(table, recording_id).parent)
        return n

    def marker(self, recording_id: str) -> dict[str, Any] | None:
        p = self.marker_path(recording_id)
        try:
            return dict(json.loads(p.read_text()))
        except FileNotFoundError:
            return None
        except (OSError, json.JSONDecodeError):
            return None

    def done_marker(self, recording_id: str) -> dict[str, Any]:
        """The marker of a done recording; KeyError naming it (and the done ones) otherwise."""
        m = self.marker(recording_id)
        if m is None or m.get("status") != "done":
            raise KeyError(
                f"recording {recording_id!r} is not in dataset {str(self.root)!r} (done: "
                f"{', '.join(self.recording_ids()) or 'none'})"
            )
        return m

    def markers(self) -> dict[str, dict[str, Any]]:
        out = {}
        folder = self.root / RECORDINGS_DIR
        if folder.is_dir():
            for p in sorted(folder.glob("*.json")):
                m = self.marker(p.stem)
                if m is not None:
                    out[p.stem] = m
        return out

    def recording_ids(self) -> list[str]:
        """Recordings whose marker says done, sorted."""
        return sorted(k for k, m in self.markers().items() if m.get("status") == "done")

    # ------------------------------------------------------------ reading
    def read_table(
        self,
        table: str,
        recording_ids: Sequence[str] | None = None,
        columns: Sequence[str] | None = None,
    ) -> pa.Table:
        """A table of these recordings (all done ones by default; one id may be given as a
        string), `recording_id` first; KeyError naming an id that is no done recording."""
        if table not in SCHEMAS:
            raise DatasetError(f"no {table!r} table in a dataset; tables: {', '.join(TABLES)}")
        if isinstance(recording_ids, str):  # one id, not its letters
            recording_ids = [recording_ids]
        if recording_ids is None:
            ids = self.recording_ids()
        else:
            ids = list(recording_ids)
            for rid in ids:  # only the markers asked for
                self.done_marker(rid)
        parts = []
        for rid in ids:
            p = self.table_path(table, rid)
            if p.exists():
                parts.append(with_recording_id(read_part(p, columns), rid))
        if not parts:
            schema = pa.schema([pa.field("recording_id", pa.string()), *SCHEMAS[table]])
            if columns:
                schema = pa.schema(
                    [schema.field(c) for c in ["recording_id", *columns] if c != "recording_id"]
                )
            return schema.empty_table()
        return pa.concat_tables(parts, promote_options="default")


def column_array(table: pa.Table, name: str) -> NDArray[Any]:
    """A column as numpy; fixed-size list columns become (N, k) arrays."""
    col = table.column(name).combine_chunks()
    if pa.types.is_fixed_size_list(col.type):
        k = col.type.list_size
        return np.asarray(col.flatten().to_numpy(zero_copy_only=False)).reshape(-1, k)
    return np.asarray(col.to_numpy(zero_copy_only=False))


def load_frames(
    dataset: str | Path | Dataset, recording_ids: Sequence[str] | None = None
) -> dict[str, NDArray[Any]]:
    """The frames table as numpy arrays: `position_m` (N, 3), `t_ns` (N,), ..."""
    ds = dataset if isinstance(dataset, Dataset) else Dataset.open(dataset)
    table = ds.read_table("frames", recording_ids)
    return {name: column_array(table, name) for name in table.column_names}


IMAGE_COLUMNS = ("color_jpeg", "depth_png_mm", "semantic_png", "semantic_groundtruth_png")
"""The keyframes' encoded images: JPEG, 16-bit PNG in mm, 8-bit PNGs of class ids."""
NO_LABEL = 255
"""The class id `load_keyframes(decode=True)` gives the pixels of a keyframe not labelled."""


def load_keyframes(
    dataset: str | Path | Dataset,
    recording_ids: Sequence[str] | None = None,
    images: bool = False,
    decode: bool = False,
) -> dict[str, NDArray[Any]]:
    """The keyframes table as numpy: `t_ns` (K,), `T_world_camera` (K, 4, 4), `fx` (K,), ...

    `images`: also the image columns as stored, encoded: `color_jpeg` (JPEG bytes),
    `depth_png_mm` (16-bit PNG bytes, mm), `semantic_png` and `semantic_groundtruth_png`
    (8-bit PNG bytes of class ids, None where absent), each a (K,) object array of `bytes`.
    `decode` (implies `images`): instead of those, the images decoded and stacked:
    `rgb` (K, H, W, 3) uint8 (zeros for a recording without colour), `depth_m` (K, H, W)
    float32 (0 invalid), `labels` and `groundtruth` (K, H, W) uint8 class ids (`NO_LABEL`,
    255, for a keyframe without them). Decoded keyframes must share one size: load the
    recordings of one camera at a time (`recording_ids`) where they differ.
    """
    ds = dataset if isinstance(dataset, Dataset) else Dataset.open(dataset)
    images = images or decode
    cols = [f.name for f in KEYFRAMES_SCHEMA if images or f.name not in IMAGE_COLUMNS]
    table = ds.read_table("keyframes", recording_ids, columns=cols)
    out = {name: column_array(table, name) for name in table.column_names}
    out["T_world_camera"] = out["T_world_camera"].reshape(-1, 4, 4)
    if decode:
        out.update(_decode_images(out, [out.pop(c) for c in IMAGE_COLUMNS]))
    return out


def _decode_images(
    keyframes: dict[str, NDArray[Any]], encoded: list[NDArray[Any]]
) -> dict[str, NDArray[Any]]:
    """`rgb`, `depth_m`, `labels`, `groundtruth` of `load_keyframes(decode=True)`."""
    color, depth, labels, truth = encoded
    sizes = {(int(h), int(w)) for h, w in zip(keyframes["height"], keyframes["width"], strict=True)}
    if len(sizes) > 1:
        ids = sorted(set(keyframes["recording_id"].tolist()))
        raise DatasetError(
            f"keyframes of {len(sizes)} sizes ({', '.join(f'{w}x{h}' for h, w in sorted(sizes))}"
            f") cannot be stacked; load the recordings of one camera at a time with "
            f"recording_ids (these are {', '.join(ids)})"
        )
    h, w = sizes.pop() if sizes else (0, 0)
    k = len(depth)
    out: dict[str, NDArray[Any]] = {
        "rgb": np.zeros((k, h, w, 3), np.uint8),
        "depth_m": np.zeros((k, h, w), np.float32),
        "labels": np.full((k, h, w), NO_LABEL, np.uint8),
        "groundtruth": np.full((k, h, w), NO_LABEL, np.uint8),
    }
    for i in range(k):
        rid, index = keyframes["recording_id"][i], int(keyframes["keyframe_index"][i])
        where = f"keyframe {index} of {rid!r}"
        if color[i]:
            out["rgb"][i] = _fit(decode_color_jpeg(color[i]), (h, w), where)
        if not depth[i]:
            raise DatasetError(f"{where} has no depth_png_mm; re-ingest the recording")
        mm = _fit(_decode_png(depth[i], np.uint16, where), (h, w), where)
        out["depth_m"][i] = mm.astype(np.float32) / np.float32(1000.0)
        for name, data in (("labels", labels[i]), ("groundtruth", truth[i])):
            if data:
                out[name][i] = _fit(_decode_png(data, np.uint8, where), (h, w), where)
    return out


def _decode_png(data: bytes, dtype: type[np.generic], where: str) -> NDArray[Any]:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != dtype or img.ndim != 2:
        raise DatasetError(
            f"{where}: a PNG column holds no readable {np.dtype(dtype).name} image; re-ingest "
            "the recording"
        )
    return np.asarray(img)


def _fit(img: NDArray[Any], size: tuple[int, int], where: str) -> NDArray[Any]:
    if img.shape[:2] != size:
        raise DatasetError(
            f"{where}: an image of {img.shape[1]}x{img.shape[0]} where the table says "
            f"{size[1]}x{size[0]}; re-ingest the recording"
        )
    return img


def decode_color_jpeg(data: bytes) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 RGB from a keyframe's `color_jpeg`."""
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DatasetError("a keyframe's color_jpeg is not a readable JPEG")
    return np.ascontiguousarray(bgr[:, :, ::-1])
