"""Hand-drawn class labels: polygons in a JSON file, rasterised to label images, and the
scores of a segmenter's labels against them.

The file (`egonav-polygon-labels`, version 1) lists images by frame name, each with its size
`[H, W]` and shapes painted in order, later over earlier: `{"class": "wall", "polygon": [[x,
y], ...]}` in pixels (x right, y down; the outline's pixels are inside), or `"rect": [x0, y0,
x1, y1]` (corners, both inside). Classes are the names of `egonav_data.classes.CLASS_NAMES`,
or `ignore` for what is not scored; what no shape covers is ignored too. Other keys (a
shape's `"what"`, the file's `"note"`) are for the person who edits it. After an edit,
`python -m egonav_data.stages.semantics.hand_labels FILE.json` writes the label PNGs beside
it (`<stem>/<frame>.labels.png`: (H, W) uint8 class ids, 255 ignored).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ...atomic import atomic_path
from ...classes import CLASS_NAMES
from ...errors import ConfigError

IGNORE = 255
"""The label of pixels that are not scored."""
FORMAT, VERSION = "egonav-polygon-labels", 1


def load_polygon_labels(path: str | Path) -> dict[str, NDArray[np.uint8]]:
    """Frame name -> label image (H, W) uint8 (class ids, IGNORE) of a polygon file."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ConfigError(f"{path}: not a readable JSON polygon-label file ({e})") from e
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ConfigError(f'{path}: no "format": "{FORMAT}"; is it a polygon-label file?')
    if doc.get("version") != VERSION:
        raise ConfigError(f"{path}: version {doc.get('version')!r}; this toolkit reads {VERSION}")
    out = {}
    for i, image in enumerate(doc.get("images", [])):
        where = f"{path}: images[{i}]"
        frame = image.get("frame") if isinstance(image, dict) else None
        if not isinstance(frame, str) or not frame:
            raise ConfigError(f'{where} has no "frame" name; give e.g. "frame": "frame-000000"')
        out[frame] = rasterise(image.get("shapes", []), _size(image.get("size"), where), where)
    return out


def rasterise(
    shapes: list[dict[str, Any]], size: tuple[int, int], where: str = "shapes"
) -> NDArray[np.uint8]:
    """The label image (H, W) uint8 of `shapes` painted in order; unpainted pixels IGNORE."""
    out = np.full(size, IGNORE, np.uint8)
    ids = {name: c for c, name in enumerate(CLASS_NAMES)} | {"ignore": IGNORE}
    for j, shape in enumerate(shapes):
        at = f"{where}.shapes[{j}]"
        cls = shape.get("class") if isinstance(shape, dict) else None
        if cls not in ids:
            raise ConfigError(
                f"{at}: class {cls!r} is not one of {', '.join(ids)}; use a class name"
            )
        pts = _points(shape, at)
        cv2.fillPoly(out, [pts], int(ids[cls]))
    return out


def write_label_pngs(path: str | Path) -> list[Path]:
    """Rasterise a polygon file's images to `<stem>/<frame>.labels.png` beside it."""
    path = Path(path)
    folder = path.with_suffix("")
    folder.mkdir(exist_ok=True)
    written = []
    for frame, labels in load_polygon_labels(path).items():
        ok, png = cv2.imencode(".png", labels)
        assert ok
        target = folder / f"{frame}.labels.png"
        with atomic_path(target) as tmp:
            tmp.write_bytes(png.tobytes())
        written.append(target)
    return written


@dataclass(frozen=True)
class LabelScore:
    """A segmenter's labels against hand labels, over the scored pixels: per-class IoU (NaN
    where the class is in neither), pixel accuracy, how many pixels were scored, and each
    class's share of the scored pixels in the segmenter's labels and in the hand labels."""

    iou: NDArray[np.float64]
    accuracy: float
    pixels: int
    predicted_share: NDArray[np.float64]
    true_share: NDArray[np.float64]

    def summary(self) -> str:
        iou = ", ".join(
            f"{n} {v:.3f}" for n, v in zip(CLASS_NAMES, self.iou, strict=True) if np.isfinite(v)
        )
        return f"accuracy {self.accuracy:.3f} over {self.pixels} px; IoU {iou}"


def score_labels(
    predicted: list[NDArray[np.uint8]],
    truth: list[NDArray[np.uint8]],
    valid: list[NDArray[np.bool_]],
    border_px: int = 4,
) -> LabelScore:
    """Scores summed over images: pixels with `valid` depth, not IGNORE in the truth and more
    than `border_px` from a class boundary of the truth (hand-drawn edges, and colour and
    depth not registered exactly, are not worth a score)."""
    inter, union = np.zeros(8), np.zeros(8)
    pred_n, true_n = np.zeros(8), np.zeros(8)
    hit = total = 0
    for p, t, v in zip(predicted, truth, valid, strict=True):
        if p.shape != t.shape or v.shape != t.shape:
            raise ConfigError(f"labels of shape {p.shape} against hand labels of {t.shape}")
        m = v & (t != IGNORE) & ~_boundary(t, border_px)
        pm, tm = p[m].astype(np.int64), t[m].astype(np.int64)
        both = np.bincount(pm * 8 + tm, minlength=64).reshape(8, 8)
        pred_n += both.sum(axis=1)
        true_n += both.sum(axis=0)
        inter += np.diag(both)
        hit += int(np.trace(both))
        total += int(m.sum())
    union = pred_n + true_n - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / union, np.nan)
    n = max(total, 1)
    return LabelScore(iou, hit / n, total, pred_n / n, true_n / n)


def _boundary(labels: NDArray[np.uint8], px: int) -> NDArray[np.bool_]:
    if px <= 0:
        return np.zeros(labels.shape, bool)
    k = np.ones((2 * px + 1, 2 * px + 1), np.uint8)
    return cv2.dilate(labels, k) != cv2.erode(labels, k)


def _size(size: object, where: str) -> tuple[int, int]:
    if (
        isinstance(size, list)
        and len(size) == 2
        and all(isinstance(v, int) and 0 < v <= 16384 for v in size)
    ):
        return int(size[0]), int(size[1])
    raise ConfigError(f'{where}: "size" is {size!r}; give [height, width] in pixels')


def _points(shape: dict[str, Any], at: str) -> NDArray[np.int32]:
    if "rect" in shape:
        r = shape["rect"]
        if not (isinstance(r, list) and len(r) == 4 and all(_number(v) for v in r)):
            raise ConfigError(f'{at}: "rect" is {r!r}; give [x0, y0, x1, y1]')
        x0, y0, x1, y1 = (round(v) for v in r)
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.int32)
    poly = shape.get("polygon")
    if not (
        isinstance(poly, list)
        and len(poly) >= 3
        and all(isinstance(p, list) and len(p) == 2 and all(_number(v) for v in p) for p in poly)
    ):
        raise ConfigError(
            f'{at}: "polygon" is {str(poly)[:60]!r}; give 3 or more [x, y] points (pixels)'
        )
    return np.round(np.array(poly, np.float64)).astype(np.int32)


def _number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and bool(np.isfinite(v))


if __name__ == "__main__":
    for target in write_label_pngs(sys.argv[1]):
        print(target)
