"""The bench with --workers 2: its runs train two at a time in processes of their own, those
on the shared VAE only once the diffusion run has made it, and the stage times count the
side-by-side runs once."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from egonav_cli.bench import BenchSize, _total_seconds, run_synthetic

from egonav_model.checkpoint import load_checkpoint


def test_side_by_side_runs_count_once_in_the_total() -> None:
    stages = {
        "synth": {"seconds": 10.0},
        "train a": {"seconds": 30.0, "parallel": True},
        "train b": {"seconds": 25.0, "parallel": True},
        "train (wall)": {"seconds": 31.0},
        "eval": {"seconds": 5.0},
    }
    assert _total_seconds(stages) == 46.0  # not 101: the two runs overlapped
    assert _total_seconds({"train a": {"seconds": 3.0}, "eval": {"seconds": 1.0}}) == 4.0


@pytest.mark.slow
def test_bench_trains_two_runs_at_a_time_on_the_right_vaes(tmp_path: Path) -> None:
    spec = BenchSize(
        "parallel",
        {"train": (1, 12.0), "test": (1, 12.0)},
        (64, 48),
        "tiny",
        vae_steps=2,
        steps={"default": 2, "cv": 0},
        eval_stride=20,
        sampler_windows=0,
    )
    models = ["diffusion", "no_attention", "rgbd_only", "cv"]
    table, results = run_synthetic(tmp_path, spec, models, 2, False, "test")
    assert set(table["models"]) == {*models, "ground_truth"}

    def vae_of(model: str) -> str:
        ck = load_checkpoint(tmp_path / "runs" / model / "model" / "best.safetensors")
        return str(ck.extra["vae_sha256"])

    # no_attention waited for the diffusion run's VAE and took it; rgbd_only trained its own
    assert vae_of("no_attention") == vae_of("diffusion") != vae_of("rgbd_only")
    assert not (tmp_path / "runs" / "no_attention" / "vae").exists()

    stages = json.loads((tmp_path / "bench.json").read_text())["stages"]
    threads = max(1, (os.cpu_count() or 1) // 2)
    for m in models:
        assert stages[f"train {m}"]["parallel"] is True
        assert stages[f"train {m}"]["threads"] == threads
    wall = stages["train (wall)"]["seconds"]
    lanes = sum(stages[f"train {m}"]["seconds"] for m in models)
    assert wall < lanes  # two at a time
    text = results.read_text()
    assert f"| total | {_total_seconds(stages):.0f} |" in text
    assert "side by side" in text

    # started again, nothing is trained and the times stay those of the run that did it
    run_synthetic(tmp_path, spec, models, 2, False, "test")
    assert json.loads((tmp_path / "bench.json").read_text())["stages"] == stages
