"""Synthetic recordings: procedural scenes, a walker, sensors, written as real containers."""

from .corridor import CorridorScene, SynthSpec, write_corridor_recording

__all__ = ["CorridorScene", "SynthSpec", "write_corridor_recording"]
