"""The recording's own class images (synthetic recordings have them)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ...errors import EgonavDataError
from .base import Keyframe


class GroundTruthSegmenter:
    name = "groundtruth"

    def __call__(self, keyframe: Keyframe) -> NDArray[np.uint8]:
        if keyframe.groundtruth is None:
            raise EgonavDataError(
                f"keyframe {keyframe.index} has no ground-truth classes (the recording had no "
                "semantic topic); use --segmenter geometric or a model"
            )
        return keyframe.groundtruth
