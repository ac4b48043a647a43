"""The store: the dataset on disk (SPEC §4), its atomic writes, and its reads."""

from __future__ import annotations

from ..atomic import (
    TMP_PREFIX,
    atomic_path,
    remove_stale_temporaries,
    temporary_path,
    write_json_atomic,
)
from .layout import (
    FORMAT_VERSION,
    FRAMES_SCHEMA,
    INFO_PATH,
    KEYFRAMES_SCHEMA,
    PART_NAME,
    RECORDINGS_DIR,
    TABLES,
    Dataset,
    column_array,
    decode_color_jpeg,
    load_frames,
    load_keyframes,
    parquet_options,
)

__all__ = [
    "FORMAT_VERSION",
    "FRAMES_SCHEMA",
    "INFO_PATH",
    "KEYFRAMES_SCHEMA",
    "PART_NAME",
    "RECORDINGS_DIR",
    "TABLES",
    "TMP_PREFIX",
    "Dataset",
    "atomic_path",
    "column_array",
    "decode_color_jpeg",
    "load_frames",
    "load_keyframes",
    "parquet_options",
    "remove_stale_temporaries",
    "temporary_path",
    "write_json_atomic",
]
