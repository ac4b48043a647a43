"""Segmenters that run a user's model: a TorchScript or ONNX file plus a label map.

The model's contract (docs/vm.md shows how to export one):
- input: one float32 image (1, 3, H, W), RGB, as `(pixel / scale - mean) / std` with the
  label map's `input` values; H, W the keyframe's size, or the label map's `input.size`;
- output: class scores (1, C, h, w) (logits or probabilities; argmax is taken) or class ids
  (1, h, w) integers, at any h, w (the ids are scaled to the keyframe, nearest neighbour);
  C the number of classes the label map lists. A model with several outputs gives its first.

The label map (JSON) names the model's classes in the order of its outputs and maps each to
one of the 8 classes of SPEC §3.3:

    {"format": "egonav-label-map", "version": 1, "name": "...",
     "input": {"size": null, "scale": 255.0, "mean": [0.485, 0.456, 0.406],
               "std": [0.229, 0.224, 0.225]},
     "classes": [["wall", "wall"], ["building", "wall"], ["sky", "other"], ...]}

`ade20k-150`, shipped with the toolkit, maps the 150 ADE20K classes.
"""

from __future__ import annotations

import json
import math
import warnings
import zipfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ...classes import CLASS_NAMES
from ...errors import ConfigError, EgonavDataError
from .base import Keyframe

SHIPPED_MAPS = ("ade20k-150",)
_PROBE_SIZE = (224, 224)  # divisible by the 14 px patches of DINOv2 and strides up to 32


@dataclass(frozen=True)
class LabelMap:
    """A model's classes (in output order) and the class id 0..7 each maps to."""

    name: str
    source_classes: tuple[str, ...]
    lut: NDArray[np.uint8]
    scale: float = 255.0
    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    std: tuple[float, float, float] = (1.0, 1.0, 1.0)
    size: tuple[int, int] | None = None  # (H, W) the model takes; None: the keyframe's

    @classmethod
    def load(cls, spec: str | Path) -> LabelMap:
        """A label map file, or the name of a shipped one (`ade20k-150`)."""
        text, where = _read_map(spec)
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"label map {where}: not JSON ({exc})") from exc
        return cls.from_dict(doc, where)

    @classmethod
    def from_dict(cls, doc: Any, where: str = "label map") -> LabelMap:
        def bad(what: str) -> ConfigError:
            return ConfigError(f"label map {where}: {what}; see docs/vm.md for the format")

        def numbers(key: str, val: Any, count: int) -> list[float]:
            ok = (
                isinstance(val, list)
                and len(val) == count
                and all(isinstance(v, int | float) and not isinstance(v, bool) for v in val)
                and all(math.isfinite(v) for v in val)
            )
            if not ok:
                raise bad(f"input.{key} is {val!r}; give {count} finite numbers")
            return [float(v) for v in val]

        if not isinstance(doc, dict) or doc.get("format") != "egonav-label-map":
            raise bad('no "format": "egonav-label-map" at the top')
        if doc.get("version") != 1:
            raise bad(f"version {doc.get('version')!r} is not one this toolkit reads (1)")
        classes = doc.get("classes")
        if not isinstance(classes, list) or not classes:
            raise bad('"classes" must be a non-empty list of [model class, egonav class] pairs')
        names: list[str] = []
        lut = np.empty(len(classes), np.uint8)
        for i, entry in enumerate(classes):
            if not (isinstance(entry, list) and len(entry) == 2):
                raise bad(f"classes[{i}] is {entry!r}, not a [model class, egonav class] pair")
            source, target = entry
            if target not in CLASS_NAMES:
                raise bad(
                    f"classes[{i}] maps {source!r} to {target!r}, which is none of "
                    f"{', '.join(CLASS_NAMES)}"
                )
            names.append(str(source))
            lut[i] = CLASS_NAMES.index(target)
        inp = doc.get("input", {})
        if not isinstance(inp, dict):
            raise bad('"input" must be an object')
        size = inp.get("size")
        if size is not None and not (
            isinstance(size, list)
            and len(size) == 2
            and all(isinstance(v, int) and v > 0 for v in size)
        ):
            raise bad(f"input.size is {size!r}; give [height, width] in pixels, or null")
        mean = numbers("mean", inp.get("mean", [0.0] * 3), 3)
        std = numbers("std", inp.get("std", [1.0] * 3), 3)
        if any(v <= 0 for v in std):
            raise bad(f"input.std is {std!r}; each must be positive")
        (scale,) = numbers("scale", [inp.get("scale", 255.0)], 1)
        if scale <= 0:
            raise bad(f"input.scale is {scale}; it must be positive")
        return cls(
            f"{doc['name']} ({where})" if doc.get("name") and doc["name"] != where else where,
            tuple(names),
            lut,
            scale,
            (float(mean[0]), float(mean[1]), float(mean[2])),
            (float(std[0]), float(std[1]), float(std[2])),
            (size[0], size[1]) if size else None,
        )

    @property
    def num_classes(self) -> int:
        return len(self.source_classes)

    def preprocess(self, rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
        """An RGB image (H, W, 3) uint8 as the model's input (1, 3, H', W') float32."""
        img: NDArray[Any] = rgb
        if self.size is not None and img.shape[:2] != self.size:
            img = cv2.resize(img, (self.size[1], self.size[0]), interpolation=cv2.INTER_LINEAR)
        x = img.astype(np.float32) / np.float32(self.scale)
        x -= np.asarray(self.mean, np.float32)
        x /= np.asarray(self.std, np.float32)
        return np.ascontiguousarray(x.transpose(2, 0, 1)[None])

    def to_classes(self, output: Any, shape: tuple[int, int], who: str) -> NDArray[np.uint8]:
        """A model's output (scores or ids) as (H, W) class ids 0..7 of a keyframe of `shape`."""
        out = np.asarray(output)
        if out.ndim == 4 and out.shape[0] == 1:
            out = out[0]
        if out.ndim == 3 and np.issubdtype(out.dtype, np.floating):
            if not np.isfinite(out).all():
                raise EgonavDataError(
                    f"{who} gives non-finite class scores (NaN or inf) for a keyframe; check "
                    "the model and its input normalisation in the label map"
                )
            if out.shape[0] != self.num_classes:
                raise EgonavDataError(
                    f"{who} gives {out.shape[0]} class scores but label map {self.name} "
                    f"lists {self.num_classes} classes; use the label map of the classes the "
                    "model was trained on"
                )
            ids = np.argmax(out, axis=0)
        elif out.ndim in (2, 3) and np.issubdtype(out.dtype, np.integer):
            ids = out[0] if out.ndim == 3 else out
            if out.ndim == 3 and out.shape[0] != 1:
                raise EgonavDataError(
                    f"{who} gives integer output of shape {tuple(np.shape(output))}; class ids "
                    "come as (1, H, W)"
                )
            if ids.size and (ids.min() < 0 or ids.max() >= self.num_classes):
                raise EgonavDataError(
                    f"{who} gives class ids {ids.min()}..{ids.max()} but label map "
                    f"{self.name} lists {self.num_classes} classes (0..{self.num_classes - 1})"
                )
        else:
            raise EgonavDataError(
                f"{who} gives output of shape {tuple(np.shape(output))} and type {out.dtype}; "
                "a segmenter gives class scores (1, C, H, W) floats or class ids (1, H, W) "
                "integers"
            )
        ids = ids.astype(np.int32)
        if ids.shape != shape:
            ids = cv2.resize(ids, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
        return self.lut[ids]


def _one_line(exc: BaseException) -> str:
    """An exception as one line: the last non-empty line of its message (TorchScript puts
    its traceback first), at most 300 characters."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    text = f"{type(exc).__name__}: {lines[-1] if lines else ''}"
    return text if len(text) <= 300 else text[:297] + "..."


def label_map_text(spec: str | Path) -> str:
    """The text of a label map file or shipped map (what resuming hashes)."""
    return _read_map(spec)[0]


def _read_map(spec: str | Path) -> tuple[str, str]:
    if str(spec) in SHIPPED_MAPS:
        ref = resources.files("egonav_data.stages.semantics") / "label_maps" / f"{spec}.json"
        return ref.read_text(encoding="utf-8"), str(spec)
    path = Path(spec)
    if not path.is_file():
        raise ConfigError(
            f"label map {str(spec)!r} is neither a file nor a shipped map "
            f"({', '.join(SHIPPED_MAPS)})"
        )
    return path.read_text(encoding="utf-8"), str(path)


def model_file(path: str | Path, kind: str) -> Path:
    """The path of a model file, which must exist."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{kind} model file {str(path)!r} does not exist; give --model FILE")
    return p


class _ModelSegmenter:
    """What the TorchScript and ONNX segmenters share: label map, input, output, and a probe
    run on construction, so that a model that is not one, or does not fit its label map,
    is refused before any recording is touched."""

    name = "model"

    def __init__(
        self,
        model: str | Path,
        label_map: str | Path = "ade20k-150",
        device: str = "cpu",
        probe_size: tuple[int, int] | None = None,
    ) -> None:
        self.device = device
        self.model_path = model_file(model, self.name)
        self.labels = LabelMap.load(label_map)
        self._who = f"{self.name} model {self.model_path.name}"
        self._load()
        probe = np.zeros((*(self.labels.size or probe_size or _PROBE_SIZE), 3), np.uint8)
        try:
            out = self._run(self.labels.preprocess(probe))
            self.labels.to_classes(out, probe.shape[:2], self._who)
        except ConfigError:
            raise
        except EgonavDataError as exc:  # the model and its label map do not fit
            raise ConfigError(str(exc)) from exc

    def _load(self) -> None:
        raise NotImplementedError

    def _infer(self, x: NDArray[np.float32]) -> Any:
        raise NotImplementedError

    def _run(self, x: NDArray[np.float32]) -> Any:
        try:
            return self._infer(x)
        except Exception as exc:
            raise EgonavDataError(
                f"{self._who} failed on an input of shape {x.shape}: {_one_line(exc)}"
                + "; it must take one float32 image (1, 3, H, W)"
                + ("" if self.labels.size else ", or set input.size in the label map")
            ) from exc

    def __call__(self, keyframe: Keyframe) -> NDArray[np.uint8]:
        out = self._run(self.labels.preprocess(keyframe.rgb))
        return self.labels.to_classes(out, keyframe.depth_m.shape, self._who)


class TorchScriptSegmenter(_ModelSegmenter):
    """A TorchScript file (torch.jit.trace or torch.jit.script, then .save), or a
    torch.export program (torch.export.save, a .pt2 file)."""

    name = "torchscript"

    def _load(self) -> None:
        import torch

        if self.device.startswith("cuda") and not torch.cuda.is_available():
            raise ConfigError(
                f"device {self.device} asked for, but torch sees no CUDA device here; use "
                "--device cpu"
            )
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                if zipfile.is_zipfile(self.model_path) and _is_exported(self.model_path):
                    self._module = torch.export.load(str(self.model_path)).module()
                    self._module.to(self.device)
                else:
                    self._module = torch.jit.load(str(self.model_path), map_location=self.device)
                    self._module.eval()
        except Exception as exc:
            raise ConfigError(
                f"{self.model_path} is not a TorchScript model or torch.export program "
                f"({_one_line(exc)}); save "
                "one with torch.jit.trace(model, example).save(path) or torch.export.save"
            ) from exc
        self._torch = torch

    def _infer(self, x: NDArray[np.float32]) -> Any:
        torch = self._torch
        with torch.inference_mode():
            out = self._module(torch.from_numpy(x).to(self.device))
        if isinstance(out, dict):
            out = next(iter(out.values()))
        if isinstance(out, list | tuple):
            out = out[0]
        if not isinstance(out, torch.Tensor):
            raise TypeError(f"the model returned {type(out).__name__}, not a tensor")
        return out.detach().cpu().numpy()


def _is_exported(path: Path) -> bool:
    """Whether a zip archive is a torch.export program (it holds serialized_exported_program
    or a models/ entry) rather than TorchScript (code/ and data.pkl)."""
    with zipfile.ZipFile(path) as z:
        return any(
            n.endswith("serialized_exported_program.json") or "/models/" in n for n in z.namelist()
        )


class OnnxSegmenter(_ModelSegmenter):
    """An ONNX file, run by onnxruntime (CPU, or CUDA with device="cuda" where installed)."""

    name = "onnx"

    def _load(self) -> None:
        import onnxruntime as ort

        providers = ["CPUExecutionProvider"]
        if self.device.startswith("cuda"):
            if "CUDAExecutionProvider" not in ort.get_available_providers():
                raise ConfigError(
                    "device cuda asked for, but this onnxruntime has no CUDA provider; "
                    "install onnxruntime-gpu, or use --device cpu"
                )
            providers.insert(0, "CUDAExecutionProvider")
        options = ort.SessionOptions()
        options.log_severity_level = 3
        try:
            self._session = ort.InferenceSession(str(self.model_path), options, providers=providers)
        except Exception as exc:
            raise ConfigError(
                f"{self.model_path} is not an ONNX model onnxruntime can load "
                f"({_one_line(exc)}); "
                "export one with torch.onnx.export"
            ) from exc
        inputs = self._session.get_inputs()
        if len(inputs) != 1:
            raise ConfigError(
                f"{self.model_path} takes {len(inputs)} inputs "
                f"({', '.join(i.name for i in inputs)}); a segmenter takes one image"
            )
        self._input = inputs[0].name

    def _infer(self, x: NDArray[np.float32]) -> Any:
        return self._session.run(None, {self._input: x})[0]
