"""Segmenters: keyframe images to the 8 classes of SPEC §3.3, behind one small interface.

Adding one is one module plus one line in `SEGMENTERS`.
"""

from __future__ import annotations

from collections.abc import Callable

from .base import Keyframe, Segmenter
from .geometric import GeometricSegmenter
from .groundtruth import GroundTruthSegmenter

SEGMENTERS: dict[str, Callable[[], Segmenter]] = {
    "groundtruth": GroundTruthSegmenter,
    "geometric": GeometricSegmenter,
}

__all__ = ["SEGMENTERS", "GeometricSegmenter", "GroundTruthSegmenter", "Keyframe", "Segmenter"]
