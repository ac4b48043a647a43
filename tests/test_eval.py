"""egonav-eval: every model on the same test windows, tables in three formats, the plots, and
one-line refusals."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from egonav_data import DatasetReader
from egonav_model import metrics as M
from egonav_model.config import load_config
from egonav_model.errors import ConfigError
from egonav_model.evaluate import EvalRequest, evaluate
from egonav_model.predictor import Predictor
from egonav_model.train import TrainRequest, train
from egonav_model.windows import Windows, WindowSpec

from .conftest import SHORT_TOML


@pytest.fixture(scope="module")
def runs(split_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("evalruns")
    toml = folder / "short.toml"
    toml.write_text(SHORT_TOML)
    out: dict[str, Path] = {}
    for variant in ("diffusion", "cv", "lstm", "cxa"):
        cfg = load_config(toml, variant=variant)
        vae = str(out["diffusion"]) if variant in ("lstm", "cxa") else None
        req = TrainRequest(
            (str(split_dataset),), str(folder / variant), cfg, max_steps=3, vae_steps=2, vae=vae
        )
        train(req)
        out[variant] = folder / variant
    return out


def sample_the_truth(monkeypatch: pytest.MonkeyPatch, dataset: Path, spec: WindowSpec,
                     split: str) -> None:  # fmt: skip
    """Replace every predictor's sampler by the recorded futures of the windows the
    evaluation reads (a spy on `Windows.batch` remembers which)."""
    w = Windows([DatasetReader(dataset)], spec, split)
    futures = {int(f): w[i]["future"] for i, f in enumerate(w.index[:, 1])}
    current: list[int] = []
    real_batch = Windows.batch

    def spy_batch(self, indices):
        out = real_batch(self, indices)
        current[:] = [int(f) for f in out["frame_index"]]
        return out

    def truth_sample(self, past, panorama, n_samples, sampler, **kw):
        f = np.stack([futures[t] for t in current]).astype(np.float64)
        return np.repeat(f[:, None], n_samples, axis=1), None

    monkeypatch.setattr(Windows, "batch", spy_batch)
    monkeypatch.setattr(Predictor, "sample_ego", truth_sample)


def _eval(*args: str) -> tuple[int, str]:
    from egonav_cli.eval import main

    res = CliRunner().invoke(main, list(args))
    return res.exit_code, res.output


def test_tables_hold_every_model_and_the_truth(
    runs: dict[str, Path], split_dataset: Path, tmp_path: Path
) -> None:
    out = tmp_path / "eval"
    models = [str(runs[m]) for m in ("diffusion", "cv", "lstm", "cxa")]
    code, text = _eval(*models, str(split_dataset), "-o", str(out), "--stride", "5",
                       "--n-samples", "4")  # fmt: skip
    assert code == 0, text
    data = json.loads((out / "metrics.json").read_text())
    assert list(data["models"]) == ["diffusion", "cv", "lstm", "cxa", "ground_truth"]
    assert data["models"]["lstm"]["stochastic"] and not data["models"]["cxa"]["stochastic"]
    # the test recording is 8 s: windows of 1 s past + 1 s future every 5 steps
    n = len(Windows([DatasetReader(split_dataset)], WindowSpec(20, 20, 20.0, 5), "test"))
    assert data["windows"] == n and n > 10
    for name in ("diffusion", "cv", "lstm", "cxa"):
        row = data["models"][name]
        for key in ("collision_free", "smoothness", "best_of_1", "best_of_4", "min_fde_4"):
            assert isinstance(row[key], float), (name, key)
            lo, hi = row["ci95"][key]
            assert lo <= row[key] <= hi
        assert row["best_of_4"] <= row["best_of_1"] and row["windows"] == n
        assert row["trajectories_per_s"] > 0
    assert data["models"]["cv"]["stochastic"] is False
    # constant velocity's samples are one prediction: best of 4 is its best of 1
    assert data["models"]["cv"]["best_of_4"] == data["models"]["cv"]["best_of_1"]
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert [r["model"] for r in rows] == ["diffusion", "cv", "lstm", "cxa", "ground_truth"]
    assert float(rows[1]["best_of_1"]) == pytest.approx(data["models"]["cv"]["best_of_1"])
    md = (out / "metrics.md").read_text()
    assert "| cv |" in md and "| ground_truth |" in md
    for png in ("samples.png", "future_panoramas.png", "curves.png"):
        assert (out / png).stat().st_size > 10_000, png


def test_constant_velocity_scores_are_the_hand_computed_ones(
    runs: dict[str, Path], split_dataset: Path, tmp_path: Path
) -> None:
    """Constant velocity needs no model: its ADE per window, from the windows' own states,
    must be what the evaluation reports (pins the past/future alignment and the averaging)."""
    res = evaluate(EvalRequest((str(runs["cv"]),), (str(split_dataset),), str(tmp_path), 7,
                               n_samples=1, plots=False))  # fmt: skip
    w = Windows([DatasetReader(split_dataset)], WindowSpec(20, 20, 20.0, 7), "test", panoramas=True)
    ades, cfs_truth = [], []
    for i in range(len(w)):
        item = w[i]
        past, fut = item["past"][:, :3].astype(np.float64), item["future"][:, :3]
        v = past[-1] - past[-2]
        pred = past[-1] + v * np.arange(1, 21)[:, None]
        ades.append(np.linalg.norm(pred - fut, axis=1).mean())
        cfs_truth.append(M.collision_free_score(fut, item["panorama"]))
    got = res.summary["models"]["cv"]
    assert got["best_of_1"] == pytest.approx(np.mean(ades), abs=1e-5)
    assert res.summary["models"]["ground_truth"]["collision_free"] == pytest.approx(
        np.mean(cfs_truth), abs=1e-6
    )


def test_a_model_that_returns_the_truth_scores_zero_error(
    runs: dict[str, Path], split_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The sampler replaced by the windows' true futures: zero ADE/FDE and the truth's CFS."""
    sample_the_truth(monkeypatch, split_dataset, WindowSpec(20, 20, 20.0, 5), "test")
    res = evaluate(EvalRequest((str(runs["cv"]),), (str(split_dataset),), str(tmp_path), 5,
                               n_samples=3, plots=False))  # fmt: skip
    row = res.summary["models"]["cv"]
    assert row["best_of_1"] == 0.0 and row["min_fde_3"] == 0.0
    assert row["collision_free"] == res.summary["models"]["ground_truth"]["collision_free"]
    assert row["smoothness"] is None and row["smoothness_left_out"] == res.windows


def test_refusals_are_one_line(runs: dict[str, Path], split_dataset: Path, tmp_path: Path) -> None:
    code, text = _eval(str(runs["cv"]), str(split_dataset), "-o", str(tmp_path / "a"),
                       "--split", "testing")  # fmt: skip
    assert code == 2 and "'testing' is not one of 'train', 'val', 'test'" in text, text
    with pytest.raises(ConfigError, match="--split 'testing' is not a split; use one of train"):
        evaluate(EvalRequest((str(runs["cv"]),), (str(split_dataset),), str(tmp_path / "a"),
                             split="testing"))  # fmt: skip
    code, text = _eval(str(runs["cv"]), str(split_dataset), "-o", str(tmp_path / "b"),
                       "--samplers", "euler")  # fmt: skip
    assert code == 2 and "unknown sampler(s) euler" in text
    broken = tmp_path / "broken.safetensors"
    broken.write_bytes(b"not a checkpoint")
    code, text = _eval(str(broken), str(split_dataset), "-o", str(tmp_path / "c"))
    assert code == 2 and "broken.safetensors" in text and len(text.strip().splitlines()) == 1
    code, text = _eval(str(runs["cv"]), str(split_dataset), "-o", str(tmp_path / "d"),
                       "--stride", "0")  # fmt: skip
    assert code == 2 and "--stride must be at least 1" in text
    for name in "abcd":
        assert not (tmp_path / name).exists()


@pytest.fixture(scope="module")
def fork_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The demo's walk (seed 2) passes a T fork at about 17 s; its sidecar records it."""
    from egonav_data.pipeline.build_vm import VmConfig, build_vm
    from egonav_data.pipeline.ingest import ingest
    from egonav_data.synth import SynthConfig, write_synthetic_recording

    folder = tmp_path_factory.mktemp("forkwalk")
    rec = folder / "walk.mcap"
    # its split is train (the scene depends on the split): the evaluation takes --split train
    write_synthetic_recording(rec, SynthConfig(duration_s=30.0, width=64, height=48, seed=2))
    assert ingest([rec], folder / "ds").ok
    assert build_vm(folder / "ds", VmConfig(segmenter="groundtruth")).ok
    return folder / "ds"


def test_fork_coverage_is_counted_and_the_truth_covers_the_branch_taken(
    split_dataset: Path, fork_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    toml = tmp_path / "cv.toml"
    toml.write_text('base = "tiny"\nvariant = "cv"\npast_steps = 20\nfuture_steps = 100\n')
    run = tmp_path / "cv"
    train(TrainRequest((str(split_dataset),), str(run), load_config(toml)))
    res = evaluate(EvalRequest((str(run),), (str(fork_dataset),), str(tmp_path / "e1"),
                               n_samples=2, plots=False, split="train"))  # fmt: skip
    forks = res.summary["forks"]
    assert forks["windows"] >= 5 and forks["forks"] >= 1
    cv = res.summary["models"]["cv"]["forks"]
    assert cv["windows"] == forks["windows"] and 0.0 <= cv["covers_taken"] <= 1.0
    # one deterministic future can never follow two branches
    assert cv["covers_all"] == 0.0
    assert "At forks" in (tmp_path / "e1" / "metrics.md").read_text()

    # the sampler replaced by the recorded future: it follows the branch taken, every time
    sample_the_truth(monkeypatch, fork_dataset, WindowSpec(20, 100, 20.0), "train")
    res = evaluate(EvalRequest((str(run),), (str(fork_dataset),), str(tmp_path / "e2"),
                               n_samples=2, plots=False, split="train"))  # fmt: skip
    assert res.summary["models"]["cv"]["forks"]["covers_taken"] == 1.0
    assert res.summary["models"]["cv"]["forks"]["covers_all"] == 0.0

    # a fork stride of 4 keeps every fork and one window in four of each (rounded up)
    req4 = EvalRequest((str(run),), (str(fork_dataset),), str(tmp_path / "e3"), n_samples=2,
                       plots=False, split="train", fork_stride=4)  # fmt: skip
    res4 = evaluate(req4)
    thin = res4.summary["forks"]
    assert thin["forks"] == forks["forks"] and thin["stride"] == 4
    assert forks["forks"] <= thin["windows"] <= (forks["windows"] + 3 * forks["forks"]) // 4
    assert thin["windows"] >= forks["windows"] // 4
    assert "one every 4 steps" in (tmp_path / "e3" / "metrics.md").read_text()
    with pytest.raises(ConfigError, match="fork-stride"):
        evaluate(EvalRequest((str(run),), (str(fork_dataset),), str(tmp_path / "e4"),
                             plots=False, split="train", fork_stride=0))  # fmt: skip


def _scores(row: dict[str, object]) -> dict[str, object]:
    """A model's figures but its speed, which no two runs share."""
    return {k: v for k, v in row.items() if k not in ("trajectories_per_s", "source")}


def test_models_evaluated_apart_and_merged_give_the_joint_table(
    runs: dict[str, Path], split_dataset: Path, tmp_path: Path
) -> None:
    """Each model in an evaluation of its own, on the windows of the longest past
    (--past-steps), then merged: every figure equals the joint evaluation's, so a model's
    samples do not depend on which models are evaluated beside it or in which order."""
    toml = tmp_path / "cv5.toml"
    toml.write_text('base = "tiny"\nvariant = "cv"\npast_steps = 5\nfuture_steps = 20\n')
    cv5 = tmp_path / "cv5"
    train(TrainRequest((str(split_dataset),), str(cv5), load_config(toml)))
    models = [str(runs["diffusion"]), str(cv5), str(runs["lstm"])]
    joint = evaluate(EvalRequest(tuple(models), (str(split_dataset),), str(tmp_path / "joint"),
                                 5, n_samples=4))  # fmt: skip
    assert joint.summary["past_steps"] == 20
    parts = []
    for m in reversed(models):  # another order: the draws stay each model's own
        part = tmp_path / f"part_{Path(m).name}"
        evaluate(EvalRequest((m,), (str(split_dataset),), str(part), 5, n_samples=4,
                             past_steps=20, plots=Path(m).name == "diffusion"))  # fmt: skip
        parts.append(part)
    code, text = _eval("--merge", *map(str, reversed(parts)), "-o", str(tmp_path / "merged"))
    assert code == 0, text
    merged = json.loads((tmp_path / "merged" / "metrics.json").read_text())
    assert list(merged["models"]) == ["diffusion", "cv", "lstm", "ground_truth"]
    assert merged["windows"] == joint.windows
    for name, row in joint.summary["models"].items():
        assert _scores(merged["models"][name]) == _scores(row), name
    assert merged["forks"] == joint.summary["forks"]
    for png in ("samples.png", "future_panoramas.png", "curves.png"):  # curves of all three
        assert (tmp_path / "merged" / png).stat().st_size > 10_000, png
    assert [r["model"] for r in csv.DictReader((tmp_path / "merged" / "metrics.csv").open())] == [
        "diffusion", "cv", "lstm", "ground_truth"
    ]  # fmt: skip

    # alone, the short-past model starts its windows earlier: more of them, not mergeable
    alone = tmp_path / "alone"
    evaluate(EvalRequest((str(cv5),), (str(split_dataset),), str(alone), 5, n_samples=4,
                         plots=False))  # fmt: skip
    assert json.loads((alone / "metrics.json").read_text())["windows"] > joint.windows
    code, text = _eval("--merge", str(parts[0]), str(alone), "-o", str(tmp_path / "m2"))
    assert code == 2 and "differ in windows" in text and "--past-steps" in text
    assert not (tmp_path / "m2").exists()
    code, text = _eval("--merge", str(parts[0]), str(parts[0]), "-o", str(tmp_path / "m3"))
    assert code == 2 and "'lstm' is in both" in text
    code, text = _eval("--merge", str(parts[0]), str(tmp_path), "-o", str(tmp_path / "m4"))
    assert code == 2 and "is not an evaluation" in text and len(text.strip().splitlines()) == 1
    code, text = _eval("--merge", str(parts[0]), "-o", str(parts[0]))
    assert code == 2 and "is one of the evaluations merged" in text
    old = tmp_path / "old"  # an evaluation from before --past-steps: refused
    old.mkdir()
    data = json.loads((parts[0] / "metrics.json").read_text())
    del data["past_steps"]
    (old / "metrics.json").write_text(json.dumps(data))
    code, text = _eval("--merge", str(old), str(parts[1]), "-o", str(tmp_path / "m5"))
    assert code == 2 and "older egonav-eval" in text and not (tmp_path / "m5").exists()
    (old / "metrics.json").write_text('{"windows": 3}')
    code, text = _eval("--merge", str(old), "-o", str(tmp_path / "m6"))
    assert code == 2 and "not an evaluation's metrics.json" in text
    # merged again without pictures: the earlier merge's are gone, not left to mislead
    code, text = _eval("--merge", *map(str, reversed(parts)), "-o", str(tmp_path / "merged"),
                       "--no-plots")  # fmt: skip
    assert code == 0, text
    assert not list((tmp_path / "merged").glob("*.png"))
    with pytest.raises(ConfigError, match="--past-steps 19 is shorter than the past of"):
        evaluate(EvalRequest(tuple(models), (str(split_dataset),), str(tmp_path / "e"),
                             past_steps=19))  # fmt: skip


def test_a_run_keeps_the_vae_its_model_stands_on_and_eval_finds_a_moved_one(
    split_dataset: Path, tmp_path: Path
) -> None:
    """A finished run resumed with more VAE steps is refused and its VAE left as it was (the
    model's latents came from those weights); a run whose VAE was moved away is refused by
    egonav-eval with the fix, and `--vae` finds it among other VAEs by its weights."""
    import shutil

    from egonav_model.checkpoint import load_checkpoint
    from egonav_model.train import TrainRequest

    toml = tmp_path / "short.toml"
    toml.write_text(SHORT_TOML)
    cfg = load_config(toml)
    run = tmp_path / "run"
    req = TrainRequest((str(split_dataset),), str(run), cfg, max_steps=2, vae_steps=2)
    train(req)
    vae_file = run / "vae" / "best.safetensors"
    sha = load_checkpoint(vae_file, kind="vae").weights_sha256
    before = vae_file.read_bytes()
    import dataclasses

    with pytest.raises(ConfigError, match="trained on the VAE of 2 steps, and --vae-steps 4"):
        train(dataclasses.replace(req, vae_steps=4))
    assert vae_file.read_bytes() == before
    again = train(req)  # the same request: finished, nothing trained
    assert again.vae is not None and again.vae.finished_before
    # the VAE moved away: refused with the fix, then found by --vae among others
    other = tmp_path / "other"
    train(TrainRequest((str(split_dataset),), str(other), cfg, max_steps=1, vae_steps=1,
                       seed=7))  # fmt: skip
    assert load_checkpoint(other / "vae" / "best.safetensors", kind="vae").weights_sha256 != sha
    kept = tmp_path / "kept_vae"
    shutil.move(run / "vae", kept)
    code, text = _eval(str(run), str(split_dataset), "-o", str(tmp_path / "e1"), "--no-plots")
    assert code == 2 and f"(weights {sha[:12]})" in text and "egonav-eval --vae PATH" in text
    assert not (tmp_path / "e1").exists()
    code, text = _eval(str(run), str(split_dataset), "-o", str(tmp_path / "e2"), "--no-plots",
                       "--vae", str(other), "--vae", str(kept))  # fmt: skip
    assert code == 0, text
    assert json.loads((tmp_path / "e2" / "metrics.json").read_text())["windows"] > 0
    # one VAE given as the Predictor's own is strict: the wrong one is refused
    from egonav_model.errors import CheckpointError

    with pytest.raises(CheckpointError, match="is not the one checkpoint"):
        Predictor.from_checkpoint(run, vae=other)
