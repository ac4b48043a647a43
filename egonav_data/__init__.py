"""EgoNav data: recordings (MCAP, ROS bags, RGB-D folders) into Parquet datasets."""

from __future__ import annotations

from ._version import __version__
from .atomic import atomic_path, write_json_atomic
from .config import IngestConfig
from .errors import (
    ConfigError,
    DatasetError,
    DecodeError,
    EgonavDataError,
    InputError,
    RecordingError,
    RoleError,
)
from .geometry import ego_frame
from .pipeline.ingest import ingest, ingest_recording
from .pipeline.parallel import cores_a_worker, map_in_processes
from .recording import open_recording
from .stages.sync import span_ids
from .store.layout import Dataset, load_frames, load_keyframes
from .store.reads import SPLITS, DatasetReader, KeyframeImages, load_panoramas
from .types import IngestReport, RecordingReport

__all__ = [
    "SPLITS",
    "ConfigError",
    "Dataset",
    "DatasetError",
    "DatasetReader",
    "DecodeError",
    "EgonavDataError",
    "IngestConfig",
    "IngestReport",
    "InputError",
    "KeyframeImages",
    "RecordingError",
    "RecordingReport",
    "RoleError",
    "__version__",
    "atomic_path",
    "cores_a_worker",
    "ego_frame",
    "ingest",
    "ingest_recording",
    "load_frames",
    "load_keyframes",
    "load_panoramas",
    "map_in_processes",
    "open_recording",
    "span_ids",
    "write_json_atomic",
]
