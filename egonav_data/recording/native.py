"""The recording layer's own messages: what the plain-file readers (TUM, 7-Scenes, ETH/UCY)
hand on, as Python objects under made-up type names, so that the rest of the pipeline treats
every format alike."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..types import CameraIntrinsics

POSE_TYPE = "egonav/msg/Pose"
IMAGE_TYPE = "egonav/msg/ImageFile"
INFO_TYPE = "egonav/msg/CameraInfo"

R_B_C = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""Rotation of an optical camera frame (x right, y down, z forward) in a body frame (x forward,
y left, z up): a camera looking straight ahead."""


def optical_extrinsic() -> NDArray[np.float64]:
    """T_B_C (4, 4) of a camera at the body origin looking along the body's +X."""
    t = np.eye(4)
    t[:3, :3] = R_B_C
    return t


@dataclass(frozen=True)
class NativePose:
    """position_m: (3,) m; orientation_xyzw: (4,) of T_W_B."""

    position_m: NDArray[np.float64]
    orientation_xyzw: NDArray[np.float64]


@dataclass(frozen=True)
class NativeImage:
    """An image file; `depth_unit_m` and `invalid_value` only for depth."""

    path: Path
    depth_unit_m: float = 0.001
    invalid_value: int | None = None


@dataclass(frozen=True)
class NativeCameraInfo:
    intrinsics: CameraIntrinsics
