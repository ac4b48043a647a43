"""Errors of the data package.

Every error says what was wrong, with which value, and what to do about it, so that a batch job
can report it in one line and go on with the next recording.
"""

from __future__ import annotations


class EgonavDataError(Exception):
    """Base class of every error the data package raises on purpose."""


class ConfigError(EgonavDataError, ValueError):
    """A configuration value is out of range or of the wrong kind."""


class RecordingError(EgonavDataError):
    """A recording cannot be opened or read: missing, unknown format, corrupt beyond salvage."""


class RoleError(RecordingError):
    """A stream role (pose, color, depth, ...) is missing or ambiguous in a recording."""


class DecodeError(RecordingError):
    """A message cannot be decoded: unsupported encoding, malformed payload."""


class DatasetError(EgonavDataError):
    """A dataset folder is of another format version, or is not a dataset at all."""


class InputError(EgonavDataError, ValueError):
    """A path to look into is neither a recording nor a dataset."""
