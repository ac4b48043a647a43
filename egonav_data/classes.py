"""The 8 classes of the visual memory, in the reference pipeline's order (SPEC §3.3)."""

from __future__ import annotations

import numpy as np

CLASS_NAMES = ("floor", "stair", "door", "wall", "obstacle", "human", "terrain", "other")
CLASS_COLORS = np.array(
    [
        [128, 128, 128],
        [230, 160, 40],
        [140, 80, 30],
        [200, 200, 170],
        [200, 50, 50],
        [150, 70, 200],
        [60, 150, 60],
        [30, 30, 40],
    ],
    np.uint8,
)
"""A colour per class, for pictures (previews)."""
