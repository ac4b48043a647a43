"""Errors of the model package.

Every error says what was wrong, with which value, and what to do about it, in one line, so that
a command line tool can print it and exit 2 without a traceback.
"""

from __future__ import annotations


class EgonavModelError(Exception):
    """Base class of every error the model package raises on purpose."""


class ConfigError(EgonavModelError, ValueError):
    """A model configuration value is out of range, of the wrong kind, or unknown."""


class ShapeError(EgonavModelError, ValueError):
    """An input tensor or array does not have the shape the model was configured for."""


class CheckpointError(EgonavModelError):
    """A checkpoint is missing, corrupt, truncated, or does not fit the model it is loaded into."""
