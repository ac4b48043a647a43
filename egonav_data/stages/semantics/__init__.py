"""Segmenters: keyframe images to the 8 classes of SPEC §3.3, behind one small interface.

Adding one is one module plus one line in `SEGMENTERS`, the name-to-factory table.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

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


class SegmenterFactory(Protocol):
    def __call__(
        self,
        model: str | Path | None,
        label_map: str | Path | None,
        device: str,
        probe_size: tuple[int, int] | None,
    ) -> Segmenter: ...


@dataclass(frozen=True)
class SegmenterEntry:
    """A segmenter's line in the registry: what it is, how to make one, whether it runs a
    model file (and so takes --model, --label-map and --device)."""

    description: str
    factory: SegmenterFactory
    runs_model: bool = False


def _model(cls: type[TorchScriptSegmenter] | type[OnnxSegmenter]) -> SegmenterFactory:
    def make(
        model: str | Path | None,
        label_map: str | Path | None,
        device: str,
        probe_size: tuple[int, int] | None,
    ) -> Segmenter:
        assert model  # check_segmenter: the model ones have one
        return cls(model, label_map or SHIPPED_MAPS[0], device, probe_size)

    return make


SEGMENTERS: dict[str, SegmenterEntry] = {
    "groundtruth": SegmenterEntry(
        "the recording's own class images (synthetic recordings have them)",
        lambda *_: GroundTruthSegmenter(),
    ),
    "geometric": SegmenterEntry(
        "classes from depth and gravity alone (no model)", lambda *_: GeometricSegmenter()
    ),
    "torchscript": SegmenterEntry(
        "a TorchScript model file (--model) with a label map", _model(TorchScriptSegmenter), True
    ),
    "onnx": SegmenterEntry(
        "an ONNX model file (--model) with a label map, run by onnxruntime",
        _model(OnnxSegmenter),
        True,
    ),
}
"""Every segmenter by name: adding one is its module plus one line here."""
MODEL_SEGMENTERS = tuple(k for k, e in SEGMENTERS.items() if e.runs_model)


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
    return SEGMENTERS[name].factory(model, label_map, device, probe_size)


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
    "SegmenterEntry",
    "SegmenterFactory",
    "TorchScriptSegmenter",
    "check_segmenter",
    "label_map_text",
    "make_segmenter",
]
