"""What a segmenter sees of a keyframe, and what it must return."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from ...types import CameraIntrinsics


@dataclass(frozen=True)
class Keyframe:
    """One keyframe, decoded. rgb (H, W, 3) uint8; depth_m (H, W) float32 (0 invalid);
    t_world_camera (4, 4); groundtruth (H, W) uint8 class ids or None."""

    index: int
    t_ns: int
    rgb: NDArray[np.uint8]
    depth_m: NDArray[np.float32]
    camera: CameraIntrinsics
    t_world_camera: NDArray[np.float64]
    groundtruth: NDArray[np.uint8] | None = None


class Segmenter(Protocol):
    """Labels every pixel of a keyframe with a class id 0..7: (H, W) uint8."""

    name: str

    def __call__(self, keyframe: Keyframe) -> NDArray[np.uint8]: ...
