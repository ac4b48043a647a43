"""EgoNav data: recordings (MCAP, ROS bags, RGB-D folders) into Parquet datasets."""

from __future__ import annotations

from ._version import __version__
from .config import IngestConfig
from .errors import (
    ConfigError,
    DatasetError,
    DecodeError,
    EgonavDataError,
    RecordingError,
    RoleError,
)
from .geometry import ego_frame
from .pipeline.ingest import ingest, ingest_recording
from .recording import open_recording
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
    "KeyframeImages",
    "RecordingError",
    "RecordingReport",
    "RoleError",
    "__version__",
    "ego_frame",
    "ingest",
    "ingest_recording",
    "load_frames",
    "load_keyframes",
    "load_panoramas",
    "open_recording",
]
