"""Synthetic recordings: procedural worlds, a walker, a RealSense-like rig, real containers."""

from .recording import SPLITS, SynthConfig, make_world, t_body_camera, write_synthetic_recording
from .sensors import Camera, DepthNoise, Renderer, SensorNoise
from .walker import Walk, plan_walk
from .world import World, build_mesh, plan_world

__all__ = [
    "SPLITS",
    "Camera",
    "DepthNoise",
    "Renderer",
    "SensorNoise",
    "SynthConfig",
    "Walk",
    "World",
    "build_mesh",
    "make_world",
    "plan_walk",
    "plan_world",
    "t_body_camera",
    "write_synthetic_recording",
]
