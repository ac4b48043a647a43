"""Segmenters: keyframe images to the 8 classes of SPEC §3.3, behind one small interface.

Adding one is one module plus one entry in `SEGMENTERS`.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError
from .base import Keyframe, Segmenter
from .geometric import GeometricSegmenter
from .groundtruth import GroundTruthSegmenter
from .model import SHIPPED_MAPS, LabelMap, OnnxSegmenter, TorchScriptSegmenter, label_map_text

SEGMENTERS: dict[str, str] = {
    "groundtruth": "the recording's own class images (synthetic recordings have them)",
    "geometric": "classes from depth and gravity alone (no model)",
    "torchscript": "a TorchScript model file (--model) with a label map",
    "onnx": "an ONNX model file (--model) with a label map, run by onnxruntime",
}
MODEL_SEGMENTERS = ("torchscript", "onnx")


def make_segmenter(
    name: str,
    model: str | Path | None = None,
    label_map: str | Path | None = None,
    device: str = "cpu",
    probe_size: tuple[int, int] | None = None,
) -> Segmenter:
    """The segmenter `name`; the model ones load and probe their model here (on a blank
    image of `probe_size` (H, W), the keyframes' size), so that a bad file is refused at
    once."""
    if name not in SEGMENTERS:
        raise ConfigError(f"unknown segmenter {name!r}; choose one of {', '.join(SEGMENTERS)}")
    if name in MODEL_SEGMENTERS:
        if not model:
            raise ConfigError(f"segmenter {name!r} runs a model: give its file (--model FILE)")
        cls = TorchScriptSegmenter if name == "torchscript" else OnnxSegmenter
        return cls(model, label_map or SHIPPED_MAPS[0], device, probe_size)
    if model:
        raise ConfigError(
            f"a model file ({model}) was given, but segmenter {name!r} runs none; use "
            f"--segmenter {' or '.join(MODEL_SEGMENTERS)}"
        )
    return GroundTruthSegmenter() if name == "groundtruth" else GeometricSegmenter()


__all__ = [
    "MODEL_SEGMENTERS",
    "SEGMENTERS",
    "SHIPPED_MAPS",
    "GeometricSegmenter",
    "GroundTruthSegmenter",
    "Keyframe",
    "LabelMap",
    "OnnxSegmenter",
    "Segmenter",
    "TorchScriptSegmenter",
    "label_map_text",
    "make_segmenter",
]
