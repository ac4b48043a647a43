"""EgoNav data: recordings (MCAP, ROS bags, RGB-D folders) into Parquet datasets."""

from __future__ import annotations

__version__ = "0.1.0"

from .config import IngestConfig
from .dataset import Dataset, load_frames, load_keyframes
from .errors import (
    ConfigError,
    DatasetError,
    DecodeError,
    EgonavDataError,
    RecordingError,
    RoleError,
)
from .ingest import ingest, ingest_recording
from .readers import open_recording
from .types import IngestReport, RecordingReport

__all__ = [
    "ConfigError",
    "Dataset",
    "DatasetError",
    "DecodeError",
    "EgonavDataError",
    "IngestConfig",
    "IngestReport",
    "RecordingError",
    "RecordingReport",
    "RoleError",
    "__version__",
    "ingest",
    "ingest_recording",
    "load_frames",
    "load_keyframes",
    "open_recording",
]
