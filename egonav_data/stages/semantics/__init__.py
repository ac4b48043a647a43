"""Segmenters: keyframe images to the 8 classes of SPEC §3.3, behind one small interface.

Adding one is one module plus one entry in `SEGMENTERS`.
"""

from __future__ import annotations

from pathlib import Path

from ...errors import ConfigError
from .base import Keyframe, Segmenter
from .geometric import GeometricSegmenter
from .groundtruth import GroundTruthSegmenter
from .model import (
    SHIPPED_MAPS,
    LabelMap,
    OnnxSegmenter,
    TorchScriptSegmenter,
    label_map_text,
    model_file,
)

SEGMENTERS: dict[str, str] = {
    "groundtruth": "the recording's own class images (synthetic recordings have them)",
    "geometric": "classes from depth and gravity alone (no model)",
    "torchscript": "a TorchScript model file (--model) with a label map",
    "onnx": "an ONNX model file (--model) with a label map, run by onnxruntime",
}
MODEL_SEGMENTERS = ("torchscript", "onnx")


def check_segmenter(
    name: str, model: str | Path | None = None, label_map: str | Path | None = None
) -> None:
    """Whether these settings fit together: a known segmenter; a model file (that exists)
    for the model ones and none for the others; a label map only with a model."""
    if name not in SEGMENTERS:
        raise ConfigError(f"unknown segmenter {name!r}; choose one of {', '.join(SEGMENTERS)}")
    if name in MODEL_SEGMENTERS:
        if not model:
            raise ConfigError(f"segmenter {name!r} runs a model: give its file (--model FILE)")
        model_file(model, name)
        return
    if model:
        raise ConfigError(
            f"a model file ({model}) was given, but segmenter {name!r} runs none; use "
            f"--segmenter {' or '.join(MODEL_SEGMENTERS)}"
        )
    if label_map:
        raise ConfigError(
            f"a label map ({label_map}) was given, but segmenter {name!r} runs no model; use "
            f"--segmenter {' or '.join(MODEL_SEGMENTERS)} with --model"
        )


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
    check_segmenter(name, model, label_map)
    if name == "groundtruth":
        return GroundTruthSegmenter()
    if name == "geometric":
        return GeometricSegmenter()
    assert model  # check_segmenter: the model ones have one
    cls = TorchScriptSegmenter if name == "torchscript" else OnnxSegmenter
    return cls(model, label_map or SHIPPED_MAPS[0], device, probe_size)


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
    "check_segmenter",
    "label_map_text",
    "make_segmenter",
]
