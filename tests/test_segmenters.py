"""Segmenters that run a user's model (TorchScript, ONNX) with a label map; their bad input."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from click.testing import CliRunner
from egonav_cli.build_vm import main as build_main

from egonav_data import ingest
from egonav_data.errors import ConfigError, EgonavDataError
from egonav_data.pipeline.build_vm import VmConfig, _keyframe_at, build_vm
from egonav_data.stages.semantics import LabelMap, make_segmenter
from egonav_data.synth import SynthConfig, write_synthetic_recording

from .conftest import snapshot
from .rigs import ingested_walk

# four model classes: "red", "green", "blue" by the strongest channel, "dark" below all
MAP = {
    "format": "egonav-label-map",
    "version": 1,
    "name": "rgb-test",
    "input": {"size": None, "scale": 255.0, "mean": [0.0, 0.0, 0.0], "std": [1.0, 1.0, 1.0]},
    "classes": [["red", "wall"], ["green", "terrain"], ["blue", "human"], ["dark", "other"]],
}


class ColourNet(torch.nn.Module):
    """Scores a class per pixel from its colour: R, G, B, and a constant 0.2 for dark."""

    def __init__(self, stride: int = 1, classes: int = 4) -> None:
        super().__init__()
        self.conv = torch.nn.Conv2d(3, classes, 1)
        with torch.no_grad():
            w = torch.zeros(classes, 3, 1, 1)
            for c in range(min(3, classes)):
                w[c, c] = 1.0
            self.conv.weight.copy_(w)
            self.conv.bias.copy_(torch.tensor([0.0, 0.0, 0.0, 0.2] + [-9.0] * (classes - 4)))
        self.stride = stride

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.stride > 1:
            x = torch.nn.functional.avg_pool2d(x, self.stride)
        return self.conv(x)


class Pooled(torch.nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.mean(dim=(2, 3))  # (1, 3): no image


def _expected(rgb: np.ndarray) -> np.ndarray:
    x = rgb.astype(np.float32) / 255.0
    scores = np.concatenate([x, np.full((*x.shape[:2], 1), 0.2, np.float32)], axis=2)
    return np.array([3, 6, 5, 7], np.uint8)[np.argmax(scores, axis=2)]


def _save(model: torch.nn.Module, path: Path, size: tuple[int, int] = (48, 64)) -> Path:
    model.eval()
    example = torch.zeros(1, 3, *size)
    side = {2: torch.export.Dim("h", min=8, max=4096), 3: torch.export.Dim("w", min=8, max=4096)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # TorchScript and the TorchScript-based ONNX export
        if path.suffix == ".pt":
            torch.jit.trace(model, example).save(str(path))
        elif path.suffix == ".pt2":
            torch.export.save(torch.export.export(model, (example,), dynamic_shapes=(side,)), path)
        else:
            torch.onnx.export(
                model,
                (example,),
                str(path),
                dynamo=False,
                input_names=["image"],
                output_names=["scores"],
                dynamic_axes={"image": {2: "h", 3: "w"}, "scores": {2: "h", 3: "w"}},
            )
    return path


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("models")
    (d / "map.json").write_text(json.dumps(MAP))
    return {
        "map": d / "map.json",
        "torchscript": _save(ColourNet(), d / "colour.pt"),
        "onnx": _save(ColourNet(), d / "colour.onnx"),
        "export": _save(ColourNet(), d / "colour.pt2"),
        "torchscript_half": _save(ColourNet(stride=2), d / "half.pt"),
        "onnx_5": _save(ColourNet(classes=5), d / "five.onnx"),
        "pooled": _save(Pooled(), d / "pooled.pt"),
    }


@pytest.fixture(scope="module")
def walk(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return ingested_walk(
        tmp_path_factory.mktemp("segwalk"), duration_s=5.0, width=96, height=64, seed=3
    )


def test_the_shipped_ade20k_map() -> None:
    m = LabelMap.load("ade20k-150")
    assert m.num_classes == 150 and len(set(m.source_classes)) == 150
    want = {
        "wall": 3,
        "floor": 0,
        "sidewalk": 0,
        "stairs": 1,
        "step": 1,
        "door": 2,
        "fence": 3,
        "chair": 4,
        "tree": 4,
        "person": 5,
        "car": 5,
        "grass": 6,
        "sand": 6,
        "sky": 7,
        "ceiling": 7,
    }
    for name, cls in want.items():
        assert m.lut[m.source_classes.index(name)] == cls, name
    assert m.source_classes[:4] == ("wall", "building", "sky", "floor")  # training order
    assert m.source_classes[149] == "flag"
    assert set(m.lut.tolist()) == set(range(8))


@pytest.mark.parametrize("kind", ["torchscript", "onnx", "export"])
def test_a_model_labels_every_keyframe_through_its_label_map(
    kind: str, models: dict[str, Path], walk: Path
) -> None:
    segmenter = "torchscript" if kind == "export" else kind  # torch.export programs too
    cfg = VmConfig(segmenter=segmenter, model=str(models[kind]), label_map=str(models["map"]))
    r = build_vm(walk, cfg, force=True)
    assert r.ok, r.summary()
    kf = pq.read_table(walk / "keyframes/recording_id=walk/part-0.parquet")
    assert set(kf.column("segmenter").to_pylist()) == {segmenter}
    for i in range(kf.num_rows):
        got = cv2.imdecode(np.frombuffer(kf.column("semantic_png")[i].as_py(), np.uint8), -1)
        want = _expected(_keyframe_at(kf, i).rgb)
        assert (got == want).mean() > 0.999  # float rounding at exact ties aside
    # the same run again is skipped; another model file is not
    assert [x.status for x in build_vm(walk, cfg).recordings] == ["skipped"]


def test_coarser_output_is_scaled_to_the_keyframe(models: dict[str, Path], walk: Path) -> None:
    seg = make_segmenter("torchscript", models["torchscript_half"], models["map"])
    kf = pq.read_table(walk / "keyframes/recording_id=walk/part-0.parquet")
    k = _keyframe_at(kf, 0)
    labels = seg(k)
    assert labels.shape == k.depth_m.shape and labels.dtype == np.uint8
    # each 2x2 block takes the class of its mean colour
    mean = cv2.resize(k.rgb, (48, 32), interpolation=cv2.INTER_AREA)
    want = np.repeat(np.repeat(_expected(mean), 2, 0), 2, 1)
    assert (labels == want).mean() > 0.95


def test_a_fixed_input_size_and_the_normalisation() -> None:
    m = LabelMap.from_dict(
        {**MAP, "input": {"size": [32, 48], "scale": 255.0, "mean": [0.5] * 3, "std": [0.25] * 3}}
    )
    rgb = np.zeros((64, 96, 3), np.uint8)
    rgb[..., 0] = 255
    x = m.preprocess(rgb)
    assert x.shape == (1, 3, 32, 48) and x.dtype == np.float32
    np.testing.assert_allclose(x[0, :, 5, 5], [2.0, -2.0, -2.0])  # (1 - .5) / .25, (0 - .5) / .25
    ids = np.zeros((1, 32, 48), np.int64)
    ids[0, :, 24:] = 2
    labels = m.to_classes(ids, (64, 96), "test")
    assert labels.shape == (64, 96) and set(labels[:, :48].ravel()) == {3}
    assert set(labels[:, 48:].ravel()) == {5}


def test_workers_run_their_own_model(models: dict[str, Path], tmp_path: Path) -> None:
    for seed in (5, 6):
        write_synthetic_recording(
            tmp_path / f"r{seed}.mcap", SynthConfig(duration_s=3.0, width=64, height=48, seed=seed)
        )
    recs = [tmp_path / "r5.mcap", tmp_path / "r6.mcap"]
    assert ingest(recs, tmp_path / "a").ok and ingest(recs, tmp_path / "b").ok
    cfg = VmConfig(segmenter="onnx", model=str(models["onnx"]), label_map=str(models["map"]))
    assert build_vm(tmp_path / "a", cfg).ok
    r = build_vm(tmp_path / "b", cfg, workers=2)
    assert r.ok and [x.status for x in r.recordings] == ["done", "done"], r.summary()
    for rid in ("r5", "r6"):
        a = pq.read_table(tmp_path / f"a/keyframes/recording_id={rid}/part-0.parquet")
        b = pq.read_table(tmp_path / f"b/keyframes/recording_id={rid}/part-0.parquet")
        assert a.column("semantic_png").to_pylist() == b.column("semantic_png").to_pylist()


def test_a_changed_model_file_is_rebuilt(
    models: dict[str, Path], walk: Path, tmp_path: Path
) -> None:
    model = tmp_path / "m.pt"
    model.write_bytes(models["torchscript"].read_bytes())
    cfg = VmConfig(segmenter="torchscript", model=str(model), label_map=str(models["map"]))
    assert build_vm(walk, cfg, force=True).ok
    model.write_bytes(models["torchscript_half"].read_bytes())
    assert [x.status for x in build_vm(walk, cfg).recordings] == ["done"]


def test_bad_models_and_label_maps_are_refused_and_the_dataset_untouched(
    models: dict[str, Path], walk: Path, tmp_path: Path
) -> None:
    before = snapshot(walk)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"this is not a model\n" * 20)
    wrong_map = tmp_path / "wrong.json"
    wrong_map.write_text(json.dumps({**MAP, "classes": MAP["classes"][:3]}))
    cases = [
        ("onnx", junk, models["map"], "not an ONNX model"),
        ("torchscript", junk, models["map"], "not a TorchScript model"),
        ("torchscript", models["pooled"], models["map"], "output of shape (1, 3)"),
        ("onnx", models["onnx_5"], models["map"], "gives 5 class scores but label map"),
        ("torchscript", models["torchscript"], wrong_map, "gives 4 class scores"),
        ("torchscript", models["torchscript"], None, "lists 150 classes"),
    ]
    for kind, model, label_map, message in cases:
        cfg = VmConfig(segmenter=kind, model=str(model), label_map=str(label_map or ""))
        with pytest.raises(EgonavDataError, match=message.replace("(", r"\(").replace(")", r"\)")):
            build_vm(walk, cfg, force=True)
        assert snapshot(walk) == before, kind
    # through the command: a clear message and exit 2, nothing written
    out = CliRunner().invoke(
        build_main,
        [
            str(walk),
            "--segmenter",
            "onnx",
            "--model",
            str(models["onnx_5"]),
            "--label-map",
            str(models["map"]),
            "--force",
        ],
    )
    assert out.exit_code == 2 and "gives 5 class scores" in out.output, out.output
    assert snapshot(walk) == before
    # and with the model that fits: done, with the time by stage in the summary
    ok = CliRunner().invoke(
        build_main,
        [
            str(walk),
            "--segmenter",
            "torchscript",
            "--model",
            str(models["torchscript"]),
            "--label-map",
            str(models["map"]),
            "--force",
            "-q",
        ],
    )
    assert ok.exit_code == 0 and "1 done" in ok.output and "segment" in ok.output, ok.output


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ({"classes": [["a", "wall"]]}, 'no "format"'),
        ({**MAP, "version": 2}, "version 2"),
        ({**MAP, "classes": [["a", "sidewalk"]]}, "maps 'a' to 'sidewalk'"),
        ({**MAP, "classes": [["a"]]}, "classes\\[0\\]"),
        ({**MAP, "input": {"std": [0, 1, 1]}}, "std"),
        ({**MAP, "input": {"size": [0, 10]}}, "input.size"),
    ],
)
def test_bad_label_maps(doc: dict, message: str, tmp_path: Path) -> None:
    p = tmp_path / "m.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match=message):
        LabelMap.load(p)


def test_segmenter_settings_that_do_not_fit(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="give its file"):
        VmConfig(segmenter="onnx")
    with pytest.raises(ConfigError, match="runs none"):
        VmConfig(segmenter="geometric", model=str(tmp_path))
    with pytest.raises(ConfigError, match="runs no model"):
        VmConfig(segmenter="geometric", label_map="ade20k-150")
    with pytest.raises(ConfigError, match="does not exist"):
        VmConfig(segmenter="onnx", model=str(tmp_path / "none.onnx"))
    with pytest.raises(ConfigError, match="neither a file nor a shipped map"):
        LabelMap.load("ade20k-151")
    (tmp_path / "x.json").write_text("{")
    with pytest.raises(ConfigError, match="not JSON"):
        LabelMap.load(tmp_path / "x.json")


class FixedSize(torch.nn.Module):
    """Works on 64x96 images alone (a learned bias the size of the image)."""

    def __init__(self) -> None:
        super().__init__()
        self.net = ColourNet()
        self.bias = torch.nn.Parameter(torch.zeros(1, 4, 64, 96))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x) + self.bias


def test_the_probe_runs_at_the_keyframes_size(walk: Path, tmp_path: Path) -> None:
    model = _save(FixedSize(), tmp_path / "fixed.onnx", (64, 96))
    (tmp_path / "map.json").write_text(json.dumps(MAP))
    cfg = VmConfig(segmenter="onnx", model=str(model), label_map=str(tmp_path / "map.json"))
    assert build_vm(walk, cfg, force=True).ok  # 96x64 keyframes: fits
    with pytest.raises(ConfigError, match="failed on an input of shape"):
        make_segmenter("onnx", model, tmp_path / "map.json")  # probed at 224x224: does not


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("mean", ["a", 0, 0]),
        ("std", [0.2, "x", 0.2]),
        ("scale", "abc"),
        ("std", [float("nan")] * 3),
    ],
)
def test_label_map_numbers_must_be_numbers(field: str, value: object, tmp_path: Path) -> None:
    doc = {**MAP, "input": {**MAP["input"], field: value}}  # type: ignore[dict-item]
    p = tmp_path / "m.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match=f"input.{field}"):
        LabelMap.load(p)
