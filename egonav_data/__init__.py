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
    "ego_frame",
    "ingest",
    "ingest_recording",
    "load_frames",
    "load_keyframes",
    "open_recording",
]
